"""64-point sweeps of continuous estimator parameters on one frame, each way
`jaxdeblur.sweep.estimate_sweep` runs them, against 64 separate `estimate_kernel` calls.

    python benchmarks/sweep.py           # 320x240 circle, two 8 x 8 grids, 3 repeats
    python benchmarks/sweep.py --quick   # 160x120, two 4 x 4 grids, 2 repeats

Grids: `sigma x grid_sigma` (both read by the solve: what the staged sweep can share is the
slicing and the starts of a grid_sigma) and `sigma x min_improvement` (the second is the motion
decision's, read on the host only: the staged sweep solves once per sigma). Ways: `staged` (the
default), one `vmap`, `lax.map`; `vmap` and `map` on the first grid only (they share nothing).

Accuracy first (per-window displacement against the separate calls, motion decision, kernel
size), then time: compile (first call) apart from steady state (median of repeats,
block_until_ready inside every path). Writes benchmarks/results/sweep{,_quick}.{json,md}.
"""

import argparse
import json
import pathlib
import time

import numpy as np

import _common  # benchmarks/ (the script's folder)

from jaxdeblur import KernelConfig, estimate_kernel, simulate
from jaxdeblur.pipeline import versions
from jaxdeblur.sweep import estimate_sweep, with_values

RESULTS = pathlib.Path(__file__).parent / "results"


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def agreement(ours, separate) -> dict:
    """Largest and median per-window displacement difference (px), same decisions and sizes."""
    du = np.array([np.abs(a.window_velocities - b.window_velocities).max() * a.window_length
                   for a, b in zip(ours, separate)])
    return {"max_px": float(du.max()), "median_px": float(np.median(du)),
            "same_motion": all(a.motion == b.motion for a, b in zip(ours, separate)),
            "same_kernel": sum(a.kernel.shape == b.kernel.shape and np.array_equal(a.kernel, b.kernel)
                               for a, b in zip(ours, separate))}


def run_grid(sim, names, axes, ways, repeats) -> dict:
    combos = [(float(a), float(b)) for a in axes[0] for b in axes[1]]
    config = KernelConfig()
    configs = [with_values(config, names, c) for c in combos]

    def separate():
        return [estimate_kernel(sim.events, sim.t_begin, sim.t_end, config=c) for c in configs]

    def swept(way):
        return estimate_sweep(sim.events, sim.t_begin, sim.t_end, config, names, combos, batch=way)[0]

    compile_s = {}
    _, compile_s["single"] = timed(lambda: estimate_kernel(sim.events, sim.t_begin, sim.t_end, config=configs[0]))
    reference = separate()
    outputs = {}
    for way in ways:
        outputs[way], compile_s[way] = timed(lambda: swept(way))
    accuracy = {way: agreement(outputs[way], reference) for way in ways}
    steady = {way: [] for way in (*ways, "separate")}
    for _ in range(repeats):
        for way in ways:
            steady[way].append(timed(lambda: swept(way))[1])
        steady["separate"].append(timed(separate)[1])
    median = {k: float(np.median(v)) for k, v in steady.items()}
    return {"names": list(names), "axes": [list(map(float, a)) for a in axes], "points": len(combos),
            "accuracy": accuracy, "compile_s": compile_s, "steady_s": median, "repeats_s": steady,
            "speedup": {way: median["separate"] / median[way] for way in ways}}


def grid_table(g: dict, repeats: int) -> list[str]:
    ways = list(g["speedup"])
    n = g["points"]
    head = " | ".join(ways)
    lines = [
        f"### {' x '.join(g['names'])} ({len(g['axes'][0])} x {len(g['axes'][1])} = {n} points)",
        "",
        f"| | {head} | separate calls |",
        "|---|" + "---|" * (len(ways) + 1),
        "| compile, s | " + " | ".join(f"{g['compile_s'][w]:.1f}" for w in ways) + f" | {g['compile_s']['single']:.1f} |",
        f"| steady, all {n} points, s (median of {repeats}) | "
        + " | ".join(f"{g['steady_s'][w]:.2f}" for w in ways) + f" | {g['steady_s']['separate']:.2f} |",
        "| per point, ms | " + " | ".join(f"{1e3 * g['steady_s'][w] / n:.1f}" for w in ways)
        + f" | {1e3 * g['steady_s']['separate'] / n:.1f} |",
        "| speed-up against separate calls | " + " | ".join(f"**{g['speedup'][w]:.2f}x**" for w in ways) + " | 1 |",
        "| largest per-window displacement difference, px | "
        + " | ".join(f"{g['accuracy'][w]['max_px']:.3g}" for w in ways) + " | |",
        "| same motion decision; identical kernels | "
        + " | ".join(f"{g['accuracy'][w]['same_motion']}; {g['accuracy'][w]['same_kernel']}/{n}" for w in ways)
        + " | |",
        "",
    ]
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    _common.record_on_exit()  # the command, commit, tree, versions and load in every results file
    size, side, repeats = ((160, 120), 4, 2) if args.quick else ((320, 240), 8, 3)
    sim = simulate("camera", "circle", sensor_size=size, blur_length=40.0 if not args.quick else 24.0, seed=0)
    sigmas = np.linspace(0.75, 2.0, side)
    grids = [
        run_grid(sim, ("sigma", "grid_sigma"), (sigmas, np.linspace(2.0, 6.0, side)), ("staged", "vmap", "map"), repeats),
        run_grid(sim, ("sigma", "min_improvement"), (sigmas, np.linspace(0.01, 0.08, side)), ("staged",), repeats),
    ]
    commit = _common.commit()
    result = {
        "command": "python benchmarks/sweep.py" + (" --quick" if args.quick else ""),
        "scene": {"image": "camera", "pattern": "circle", "sensor_size": list(size), "events": len(sim.events)},
        "grids": grids, "machine": _common.machine(), "versions": versions(), "commit": commit,
    }
    RESULTS.mkdir(exist_ok=True)
    stem = "sweep_quick" if args.quick else "sweep"
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=2) + "\n")
    md = [
        f"# Sweep: {grids[0]['points']}-point grids, each way of `estimate_sweep` against separate calls",
        "",
        f"Command: `{result['command']}` (commit {commit}). Scene: camera/circle {size[0]}x{size[1]}, "
        f"{len(sim.events):,} events. " + _common.load_sentence(result["machine"]),
        "",
        "Accuracy is checked before timing, against the separate calls: `staged` runs the same stages "
        "of the core as one call, compiled apart; `vmap` sums the IWEs in another float order and "
        "carries that to a few hundredths of a px.",
        "",
    ]
    for g in grids:
        md += grid_table(g, repeats)
    (RESULTS / f"{stem}.md").write_text("\n".join(md))
    print("\n".join(md))


if __name__ == "__main__":
    main()
