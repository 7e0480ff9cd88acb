"""A 64-point sweep of continuous estimator parameters on one frame: one vmapped solve
(`jaxdeblur.sweep.estimate_sweep`), and the same points one after another in one program
(`batch="map"`, `jax.lax.map`), against 64 separate `estimate_kernel` calls.

    python benchmarks/sweep.py           # 320x240 circle, 8 sigma x 8 grid_sigma = 64 points, 3 repeats
    python benchmarks/sweep.py --quick   # 160x120, 4 x 4 = 16 points, 2 repeats

Accuracy first (the two must agree: per-window displacement, motion decision, kernel size),
then time: compile (first call) apart from steady state (median of repeats, block_until_ready
inside both paths). Writes benchmarks/results/sweep{,_quick}.{json,md}.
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    _common.record_on_exit()  # the command, commit, tree, versions and load in every results file
    size, side, repeats = ((160, 120), 4, 2) if args.quick else ((320, 240), 8, 3)
    sim = simulate("camera", "circle", sensor_size=size, blur_length=40.0 if not args.quick else 24.0, seed=0)
    names = ("sigma", "grid_sigma")
    sigmas = np.linspace(0.75, 2.0, side)
    grid_sigmas = np.linspace(2.0, 6.0, side)
    combos = [(float(a), float(b)) for a in sigmas for b in grid_sigmas]
    config = KernelConfig()
    configs = [with_values(config, names, c) for c in combos]

    # compile (first calls) apart
    t = time.perf_counter()
    batched, _ = estimate_sweep(sim.events, sim.t_begin, sim.t_end, config, names, combos)
    compile_vmapped = time.perf_counter() - t
    t = time.perf_counter()
    mapped, _ = estimate_sweep(sim.events, sim.t_begin, sim.t_end, config, names, combos, batch="map")
    compile_map = time.perf_counter() - t
    t = time.perf_counter()
    estimate_kernel(sim.events, sim.t_begin, sim.t_end, config=configs[0])
    compile_single = time.perf_counter() - t
    separate = [estimate_kernel(sim.events, sim.t_begin, sim.t_end, config=c) for c in configs]

    # accuracy
    du = np.array([np.abs(b.window_velocities - s.window_velocities).max() * b.window_length
                   for b, s in zip(batched, separate)])
    du_map = np.array([np.abs(b.window_velocities - s.window_velocities).max() * b.window_length
                       for b, s in zip(mapped, separate)])
    same_motion = all(b.motion == s.motion == m.motion for b, s, m in zip(batched, separate, mapped))
    same_size = sum(b.kernel.shape == s.kernel.shape for b, s in zip(batched, separate))
    truth = [sim.velocity(s.window_times) for s in separate]

    def verr(e, vt):
        return float(np.median(np.linalg.norm(e.velocities - vt, axis=1) / np.linalg.norm(vt, axis=1)))

    err_b = np.array([verr(b, vt) for b, vt in zip(batched, truth)])
    err_s = np.array([verr(s, vt) for s, vt in zip(separate, truth)])

    # steady state
    t_vmapped, t_separate, t_map = [], [], []
    for _ in range(repeats):
        t = time.perf_counter()
        estimate_sweep(sim.events, sim.t_begin, sim.t_end, config, names, combos)
        t_vmapped.append(time.perf_counter() - t)
        t = time.perf_counter()
        estimate_sweep(sim.events, sim.t_begin, sim.t_end, config, names, combos, batch="map")
        t_map.append(time.perf_counter() - t)
        t = time.perf_counter()
        for c in configs:
            estimate_kernel(sim.events, sim.t_begin, sim.t_end, config=c)
        t_separate.append(time.perf_counter() - t)
    med_v, med_s, med_m = float(np.median(t_vmapped)), float(np.median(t_separate)), float(np.median(t_map))
    commit = _common.commit()
    result = {
        "command": "python benchmarks/sweep.py" + (" --quick" if args.quick else ""),
        "scene": {"image": "camera", "pattern": "circle", "sensor_size": list(size), "events": len(sim.events)},
        "points": len(combos), "swept": {"sigma": sigmas.tolist(), "grid_sigma": grid_sigmas.tolist()},
        "accuracy": {
            "max_window_displacement_difference_px": float(du.max()),
            "median_window_displacement_difference_px": float(np.median(du)),
            "map_max_window_displacement_difference_px": float(du_map.max()),
            "same_motion_decision": same_motion,
            "same_kernel_size": f"{same_size}/{len(combos)}",
            "velocity_error_vmapped_median": float(np.median(err_b)),
            "velocity_error_separate_median": float(np.median(err_s)),
        },
        "compile_s": {"vmapped": compile_vmapped, "map": compile_map, "single": compile_single},
        "steady_s": {"vmapped_all": med_v, "map_all": med_m, "separate_all": med_s, "vmapped_repeats": t_vmapped,
                     "map_repeats": t_map, "separate_repeats": t_separate},
        "per_point_ms": {"vmapped": 1e3 * med_v / len(combos), "map": 1e3 * med_m / len(combos),
                         "separate": 1e3 * med_s / len(combos)},
        "speedup": med_s / med_v,
        "speedup_map": med_s / med_m,
        "machine": _common.machine(),
        "versions": versions(), "commit": commit,
    }
    RESULTS.mkdir(exist_ok=True)
    stem = "sweep_quick" if args.quick else "sweep"
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=2) + "\n")
    a = result["accuracy"]
    md = [
        f"# Sweep: {len(combos)} points (sigma x grid_sigma) vmapped vs separate calls",
        "",
        f"Command: `{result['command']}` (commit {commit}). Scene: camera/circle {size[0]}x{size[1]}, "
        f"{len(sim.events):,} events. " + _common.load_sentence(result["machine"]),
        "",
        "| | vmapped (one solve) | lax.map (one program) | separate calls |",
        "|---|---|---|---|",
        f"| compile, s | {compile_vmapped:.1f} | {compile_map:.1f} | {compile_single:.1f} |",
        f"| steady, all {len(combos)} points, s (median of {repeats}) | {med_v:.2f} | {med_m:.2f} | {med_s:.2f} |",
        f"| per point, ms | {1e3 * med_v / len(combos):.1f} | {1e3 * med_m / len(combos):.1f} | "
        f"{1e3 * med_s / len(combos):.1f} |",
        f"| median velocity error vs truth | {a['velocity_error_vmapped_median']:.4f} | | "
        f"{a['velocity_error_separate_median']:.4f} |",
        "",
        f"Speed-up against separate calls: vmapped **{result['speedup']:.2f}x**, lax.map "
        f"**{result['speedup_map']:.2f}x**.",
        "",
        f"Agreement (checked before timing): per-window displacement differs by at most "
        f"{a['max_window_displacement_difference_px']:.3f} px (median over points "
        f"{a['median_window_displacement_difference_px']:.3f} px); the vmapped program sums in another "
        f"float order, so it is not bit-identical (lax.map: at most "
        f"{a['map_max_window_displacement_difference_px']:.3f} px). Same motion decision: {same_motion}; same kernel size: "
        f"{a['same_kernel_size']}.",
        "",
    ]
    (RESULTS / f"{stem}.md").write_text("\n".join(md))
    print("\n".join(md))


if __name__ == "__main__":
    main()
