"""Speed and kernel under a band-limited pixel, with and without `pixel_lag="correct"`.

    python benchmarks/pixel_lag.py           # 2 simulators x 5 pixels x 3 speeds x 2 paths
    python benchmarks/pixel_lag.py --quick   # eventcv, 200 Hz and ideal, 1000 px/s, wave

Issue 14's check of item 2: the median speed ratio (|v_est| / |v_true| over the windows, after
the refit) across photoreceptor cut-offs of 30 to 1000 Hz and speeds of 100 to 3000 px/s, for
two independent pixel models: jaxdeblur's simulator with its photoreceptor
(`simulate(photoreceptor_hz=...)`) and `eventcv.simulate` (`cutoff_hz`, its default noise), on
the same jaxdeblur frames (`benchmarks/heldout.py`'s `build`); "ideal" is jaxdeblur without a
photoreceptor and eventcv at 1e5 Hz. Camera image, 240x180, 40 ms; straight line and wave.
Each scene estimated with the default `KernelConfig` and with `pixel_lag="correct"`; kernel NCC
against the true kernel beside the ratio. Nothing here is tuned. Writes
`benchmarks/results/pixel_lag{,_quick}.{json,md}`.
"""

import argparse
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402
import heldout  # noqa: E402
import suites  # noqa: E402
from bandwidth import speed_ratio  # noqa: E402

import jaxdeblur as jd  # noqa: E402

EXPOSURE = 0.04  # s
SENSOR = (240, 180)
IDEAL = 1e5  # Hz: eventcv's stand-in for an ideal pixel


def scene_events(simulator: str, path: str, cutoff: float | None, speed: float, seed: int):
    """`(sim, events)` of one scene: jaxdeblur's own events (its photoreceptor at `cutoff`, or
    none) or eventcv's on jaxdeblur's frames (`cutoff`, or `IDEAL`)."""
    scene = suites.Scene(f"{simulator}/{path}/{cutoff}/{speed:g}", "camera", path, seed=seed,
                         sensor_size=SENSOR, blur_length=speed * EXPOSURE, exposure=EXPOSURE,
                         simulator=simulator)
    if simulator == "eventcv":
        return heldout.build(scene, cutoff_hz=IDEAL if cutoff is None else cutoff)
    return heldout.build(scene, photoreceptor_hz=cutoff)


def pixel(cutoff: float | None) -> str:
    return "ideal" if cutoff is None else f"{cutoff:g}"


def ratio(est, sim) -> float:
    return speed_ratio(est.velocities, sim.velocity(est.window_times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    rec = _common.record()
    start = time.time()
    simulators = ("eventcv",) if args.quick else ("jaxdeblur", "eventcv")
    cutoffs = (200.0, None) if args.quick else (30.0, 100.0, 300.0, 1000.0, None)
    speeds = (1000.0,) if args.quick else (100.0, 1000.0, 3000.0)
    paths = ("wave",) if args.quick else ("line", "wave")
    rows = []
    for k, (simulator, path, cutoff, speed) in enumerate(
            (s, p, c, v) for s in simulators for p in paths for c in cutoffs for v in speeds):
        sim, events = scene_events(simulator, path, cutoff, speed, seed=300 + k)
        row = {"simulator": simulator, "path": path, "cutoff_hz": cutoff, "speed_px_per_s": speed,
               "events": int(len(events.time_slice(sim.t_begin, sim.t_end)))}
        for mode in ("off", "correct"):
            est = jd.estimate_kernel(events, sim.t_begin, sim.t_end, config=jd.KernelConfig(pixel_lag=mode))
            row[f"ratio_{mode}"] = ratio(est, sim)
            row[f"ncc_{mode}"] = float(jd.kernel_ncc(est.kernel, sim.kernel))
            row[f"motion_{mode}"] = bool(est.motion)
        rows.append(row)
        print(f"{simulator:9s} {path:4s} {pixel(cutoff):>5s} Hz {speed:6g} px/s {row['events']:>9,} ev  ratio "
              f"{row['ratio_off']:.3f} -> {row['ratio_correct']:.3f}  NCC {row['ncc_off']:.3f} -> "
              f"{row['ncc_correct']:.3f}", flush=True)
    lagging = [r for r in rows if r["cutoff_hz"] is not None]
    within = {m: sum(abs(r[f"ratio_{m}"] - 1) <= 0.01 for r in lagging) for m in ("off", "correct")}
    md = ["# Speed and kernel under a band-limited pixel, with and without `pixel_lag=\"correct\"`", "",
          f"Camera, {SENSOR[0]}x{SENSOR[1]}, {1e3 * EXPOSURE:g} ms, default `KernelConfig` against "
          "`KernelConfig(pixel_lag=\"correct\")`. Ratio: median over windows of |v_est| / |v_true| after "
          "the refit (1 is right); cut-off: the photoreceptor's for a white pixel (jaxdeblur's "
          "`photoreceptor_hz`, eventcv's `cutoff_hz`), ideal: jaxdeblur without one, eventcv at 1e5 Hz.", "",
          f"Band-limited scenes with the ratio within 1 % of 1: {within['off']} of {len(lagging)} as recorded, "
          f"{within['correct']} of {len(lagging)} corrected.", "",
          "| simulator | path | cut-off, Hz | speed, px/s | events | ratio off / correct | NCC off / correct |",
          "|---|---|---|---|---|---|---|"]
    md += [f"| {r['simulator']} | {r['path']} | {pixel(r['cutoff_hz'])} | "
           f"{r['speed_px_per_s']:g} | {r['events']:,} | {r['ratio_off']:.3f} / {r['ratio_correct']:.3f} | "
           f"{r['ncc_off']:.3f} / {r['ncc_correct']:.3f} |" for r in rows]
    stem = "pixel_lag_quick" if args.quick else "pixel_lag"
    js, mdp = _common.write_results(stem, {"rows": rows, "within_1pct": within}, md, rec, time.time() - start)
    print("wrote", js, mdp)


if __name__ == "__main__":
    main()
