"""How many windows each pass of the solve should vmap (`KernelConfig.window_batch`).

    python benchmarks/window_batch.py

One 346x260 scene (scikit-image camera, spiral path, 40 px of blur), its events thinned
(seeded) to 100 k and 250 k and kept whole (about 1.5 M); N = 8 windows. For each count, the
compiled per-window core (`_estimate.solve_windows`, the solve alone: no slicing, no kernel) runs
with 1, 2 and 8 windows per pass, with and without the consistency pass. All variants are
compiled first, then timed in turn (12 rounds, so that a slow spell of a shared machine falls on
all of them alike): the fastest and the median round. Accuracy first: each variant's per-window
displacements against the 8-per-pass variant's (the same solves; they should agree to within the
solver's tolerance, 0.01 px) and the result codes.

Writes `benchmarks/results/window_batch.json` and `.md`.
"""

import pathlib
import sys
import time

import jax
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402
import heldout  # noqa: E402

import jaxdeblur as jd  # noqa: E402
from jaxdeblur import _estimate, _solve  # noqa: E402  (documented internals: the core's stages)

COUNTS = (100_000, 250_000, None)  # None: every event of the scene
BATCHES = (1, 2, 8)
ROUNDS = 12


def run_count(sim, n_events) -> list[dict]:
    """Every variant at one event count: compile, check against 8 per pass, time in turn."""
    ev = sim.events if n_events is None else heldout.thin(sim.events, n_events, seed=0)
    runs = {}
    for consistency in (True, False):
        for batch in BATCHES:
            cfg = jd.KernelConfig(window_batch=batch, consistency=consistency)
            exposure = _estimate.prepare_exposure(ev, sim.t_begin, sim.t_end, cfg)
            key = _estimate.frame_key(cfg)

            def solve(w=exposure.windows, cfg=cfg, key=key):
                return jax.block_until_ready(_estimate.solve_windows(w, cfg, key))

            runs[(batch, consistency)] = (solve, solve())
    times = {v: [] for v in runs}
    for _ in range(ROUNDS):
        for v, (solve, _) in runs.items():
            start = time.perf_counter()
            solve()
            times[v].append(time.perf_counter() - start)
    rows = []
    for (batch, consistency), (_, sol) in runs.items():
        ref = runs[(BATCHES[-1], consistency)][1]
        rows.append({
            "events": int(len(ev.t)), "window_batch": batch, "consistency": consistency,
            "fastest_ms": 1e3 * min(times[(batch, consistency)]),
            "median_ms": 1e3 * float(np.median(times[(batch, consistency)])),
            "max_displacement_difference_px": float(np.abs(np.asarray(sol.displacement)
                                                           - np.asarray(ref.displacement)).max()),
            "same_results": _solve.result_names(sol.result) == _solve.result_names(ref.result),
            "steps": np.asarray(sol.steps).tolist(),
        })
    return rows


def markdown(rows: list[dict]) -> list[str]:
    lines = ["# Windows per pass of the solve (`KernelConfig.window_batch`)", "",
             "Scene: camera, spiral, 346x260, 40 px; N = 8; the compiled core alone, all variants "
             f"timed in turn ({ROUNDS} rounds). Differences against 8 windows per pass (same "
             "consistency setting).", "",
             "| events | consistency pass | windows per pass | fastest ms | median ms | largest displacement difference, px | same result codes |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['events']:,} | {'on' if r['consistency'] else 'off'} | {r['window_batch']} | "
                     f"{r['fastest_ms']:.1f} | {r['median_ms']:.1f} | {r['max_displacement_difference_px']:.4f} | "
                     f"{r['same_results']} |")
    return lines


def main() -> None:
    rec = _common.record()
    start = time.perf_counter()
    sim = jd.simulate("camera", "spiral", sensor_size=(346, 260), blur_length=40.0, seed=0)
    rows = []
    for n in COUNTS:
        part = run_count(sim, n)
        rows += part
        print(*(f"{r['events']} b{r['window_batch']} {'cons' if r['consistency'] else 'no-cons'} "
                f"{r['fastest_ms']:.1f} ms" for r in part), sep="\n", flush=True)
    paths = _common.write_results("window_batch", {"rows": rows}, markdown(rows), rec,
                                  time.perf_counter() - start)
    print("wrote", *paths)


if __name__ == "__main__":
    main()
