"""Kernel estimation time of the joint trajectory route against the paper route, one run.

    python benchmarks/joint_speed.py            # 100 k and 250 k events, 5 repeats
    python benchmarks/joint_speed.py --quick    # 100 k events, 2 repeats

The scene of `jaxdeblur bench` (camera, spiral path, 346x260, 40 px, events thinned seeded to
each count). Per count and route (`KernelConfig(trajectory="paper" | "joint")`): accuracy first
(kernel NCC against the true kernel), then the first call (compile included) and the steady
state: the two routes' calls alternate after a warm-up, median of the repeats and of each
stage's time, so that both see the same machine load.

Writes `benchmarks/results/joint_speed[_quick].json` and `.md`.
"""

import argparse
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402

import numpy as np  # noqa: E402

import jaxdeblur as jd  # noqa: E402
from jaxdeblur._bench import _thin  # noqa: E402  (the command's own thinning)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    counts, repeats = ((100_000,), 3) if args.quick else ((100_000, 250_000), 9)
    rec = _common.record()
    start = time.perf_counter()
    sim = jd.simulate("camera", "spiral", sensor_size=(346, 260), blur_length=40.0,
                      contrast_threshold=0.1, seed=0)
    rows = []
    for n in counts:
        events = _thin(sim.events, n, 0)
        calls = {route: (lambda c=jd.KernelConfig(trajectory=route):
                         jd.estimate_kernel(events, sim.t_begin, sim.t_end, config=c))
                 for route in ("paper", "joint")}
        first = {}
        for route, call in calls.items():
            t0 = time.perf_counter()
            first[route] = (call(), time.perf_counter() - t0)
            call()  # warm-up
        times, stages = {r: [] for r in calls}, {r: [] for r in calls}
        for _ in range(repeats):
            for route, call in calls.items():
                t0 = time.perf_counter()
                est = call()
                times[route].append(time.perf_counter() - t0)
                stages[route].append(est.timings)
        for route in calls:
            est, first_s = first[route]
            steady = float(np.median(times[route]))
            rows.append({"events": n, "trajectory": route, "kernel_ncc": jd.kernel_ncc(est.kernel, sim.kernel),
                         "joint_kept": None if est.joint is None else est.joint.kept,
                         "first_call_s": first_s, "compile_s": max(first_s - steady, 0.0), "steady_s": steady,
                         "stages_s": {k: float(np.median([s[k] for s in stages[route]])) for k in est.timings}})
            print(rows[-1], flush=True)
    lines = ["# Joint trajectory route against the paper route: kernel estimation time",
             "camera, spiral, 346x260, 40 px, events thinned (seeded); steady = median of "
             f"{repeats} after a warm-up, the two routes' calls alternating; stages: medians of the same calls.", "",
             "| events | route | kernel NCC | steady ms | compile s | joint / paper (steady) | stages ms |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        paper = next(p for p in rows if p["events"] == r["events"] and p["trajectory"] == "paper")
        stages = ", ".join(f"{k} {1e3 * v:.0f}" for k, v in r["stages_s"].items())
        lines.append(f"| {r['events']:,} | {r['trajectory']} | {r['kernel_ncc']:.3f} | {1e3 * r['steady_s']:.0f} | "
                     f"{r['compile_s']:.1f} | {r['steady_s'] / paper['steady_s']:.2f} | {stages} |")
    paths = _common.write_results("joint_speed" + ("_quick" if args.quick else ""), {"rows": rows}, lines, rec,
                                  time.perf_counter() - start)
    print("wrote", *paths)


if __name__ == "__main__":
    main()
