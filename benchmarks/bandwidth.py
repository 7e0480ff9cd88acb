"""How the photoreceptor's bandwidth shortens the estimated speed (issue 14, item 2).

    python benchmarks/bandwidth.py           # 2 images x 2 paths x 4 cut-offs x 2 speeds
    python benchmarks/bandwidth.py --quick   # gravel, wave, 3 cut-offs, 2500 px/s

Events from `eventcv.simulate`, whose pixel is a first-order low-pass of log intensity with the
cut-off `cutoff_hz` for a white pixel (lower in darker pixels), with its default noise otherwise;
the frames and the truth from jaxdeblur's simulator (`benchmarks/heldout.py`'s `build`: the same
sub-frames, at most 0.25 px apart). Paths: a straight line at constant speed, and the wave (its
velocity turning inside the exposure); images: camera (large structures) and gravel (fine
texture); 240x180, 40 ms exposures; the speed is the path length over the exposure. All scenes
are estimated in `estimate_kernels` calls of 8 frames with the default `KernelConfig`.

Per (cut-off, speed): the median over the windows of |v_est| / |v_true|, for the per-window
solves (raw) and after the refit, next to speed x tau, the white pixel's lag in px
(tau = 1 / (2 pi cutoff)), and the kernel NCC against the true kernel. Then the delay test: the
wave scenes at 200 Hz estimated again with every event time moved earlier by `d` (0 to 2.4 ms),
to see whether the pixel's delay explains the error. Last, every scene with the pixel-lag
correction (`KernelConfig(pixel_lag="correct")`) against without, in kernel NCC and in the PSNR
gap of Cho to the true kernel: the tuning set of `_lag.py`'s constants. Writes
`benchmarks/results/bandwidth{,_quick}.{json,md}`.
"""

import argparse
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402
import heldout  # noqa: E402
import suites  # noqa: E402

import jaxdeblur as jd  # noqa: E402

EXPOSURE = 0.04  # s
SENSOR = (240, 180)
DELAY_CUTOFF = 200.0  # Hz, eventcv's default
SHIFTS = (0.0, 0.4e-3, 0.8e-3, 1.2e-3, 1.6e-3, 2.4e-3)  # s, event times moved earlier


def speed_ratio(velocities: np.ndarray, truth: np.ndarray) -> float:
    """Median over windows of |v| / |v_true| (`[N, 2]` px/s each)."""
    return float(np.median(np.linalg.norm(velocities, axis=1) / np.linalg.norm(truth, axis=1)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    rec = _common.record()
    start = time.time()
    images, paths = (("gravel",), ("wave",)) if args.quick else (("camera", "gravel"), ("line", "wave"))
    cutoffs = (30.0, 200.0, 1e5) if args.quick else (30.0, 100.0, 200.0, 1e5)  # Hz
    speeds = (2500.0,) if args.quick else (750.0, 2500.0)  # px/s
    grid = [(i, p, c, v) for i in images for p in paths for c in cutoffs for v in speeds]
    items, sims = [], []
    for k, (image, path, cutoff, speed) in enumerate(grid):
        scene = suites.Scene(f"{image}/{path}/{cutoff:g}Hz/{speed:g}", image, path, seed=k,
                             sensor_size=SENSOR, blur_length=speed * EXPOSURE, exposure=EXPOSURE,
                             simulator="eventcv")
        sim, events = heldout.build(scene, cutoff_hz=cutoff)
        sims.append(sim)
        items.append((events, sim.t_begin, sim.t_end))
        print(f"{scene.name}: {len(events.time_slice(sim.t_begin, sim.t_end)):,} events", flush=True)
    # (scene index, shift): every scene unshifted, then the delay test's shifted copies
    cases = [(k, 0.0) for k in range(len(grid))]
    cases += [(k, d) for k, (_, path, cutoff, _) in enumerate(grid)
              if path == "wave" and cutoff == DELAY_CUTOFF for d in SHIFTS[1:]]
    for k, d in cases[len(grid):]:
        ev = items[k][0]
        items.append((jd.Events(ev.x, ev.y, ev.t - d, ev.p, ev.sensor_size), *items[k][1:]))
    # 8 frames per compiled call: all 52 at once pad to the longest window (3.5 M events in the
    # fastest gravel scene) and need more memory than the machine has.
    estimates = jd.estimate_kernels(items, config=jd.KernelConfig(), batch_size=8)
    # The pixel-lag correction (`KernelConfig(pixel_lag="correct")`) on every unshifted scene.
    lagged = jd.estimate_kernels(items[:len(grid)], config=jd.KernelConfig(pixel_lag="correct"), batch_size=8)
    lag_rows = []
    for k, (off, fixed) in enumerate(zip(estimates[:len(grid)], lagged)):
        (image, path, cutoff, speed), sim = grid[k], sims[k]
        blurred, sharp = heldout.grey(sim.blurred), heldout.grey(sim.sharp)
        oracle = jd.psnr(sharp, np.asarray(jd.deconvolve(blurred, sim.kernel, method="cho")))
        gap = {name: jd.psnr(sharp, np.asarray(jd.deconvolve(blurred, e.kernel, method="cho"))) - oracle
               for name, e in (("off", off), ("correct", fixed))}
        lag_rows.append({"image": image, "path": path, "cutoff_hz": cutoff, "speed_px_per_s": speed,
                         "interval_growth": fixed.pixel_lag["interval_growth"],
                         "ncc_off": float(jd.kernel_ncc(off.kernel, sim.kernel)),
                         "ncc_correct": float(jd.kernel_ncc(fixed.kernel, sim.kernel)),
                         "gap_off_db": gap["off"], "gap_correct_db": gap["correct"]})
        print(f"lag {image:7s} {path:5s} {cutoff:8g} Hz {speed:6g} px/s growth {lag_rows[-1]['interval_growth']:.3f}  "
              f"NCC {lag_rows[-1]['ncc_off']:.3f} -> {lag_rows[-1]['ncc_correct']:.3f}  "
              f"gap {gap['off']:+.2f} -> {gap['correct']:+.2f} dB", flush=True)
    measured = []
    for (k, d), est, (events, t0, t1) in zip(cases, estimates, items):
        (image, path, cutoff, speed), sim = grid[k], sims[k]
        truth = sim.velocity(est.window_times)
        measured.append({"image": image, "path": path, "cutoff_hz": cutoff, "speed_px_per_s": speed,
                         "shift_s": d, "events": len(events.time_slice(t0, t1)),
                         "lag_px": speed / (2 * np.pi * cutoff), "motion": bool(est.motion),
                         "ratio_raw": speed_ratio(est.window_velocities, truth),
                         "ratio_refit": speed_ratio(est.velocities, truth),
                         "kernel_ncc": float(jd.kernel_ncc(est.kernel, sim.kernel))})
    rows = measured[:len(grid)]
    for r in rows:
        print(f"{r['image']:7s} {r['path']:5s} cutoff {r['cutoff_hz']:8g} Hz  speed {r['speed_px_per_s']:6g} px/s  "
              f"lag {r['lag_px']:6.2f} px  ratio raw {r['ratio_raw']:.3f} refit {r['ratio_refit']:.3f}  "
              f"NCC {r['kernel_ncc']:.3f}", flush=True)
    delays = sorted((r for r in measured if r["path"] == "wave" and r["cutoff_hz"] == DELAY_CUTOFF),
                    key=lambda r: (r["image"], r["speed_px_per_s"], r["shift_s"]))
    for r in delays:
        print(f"delay {r['image']:7s} {r['speed_px_per_s']:6g} px/s  events {1e3 * r['shift_s']:.1f} ms earlier: "
              f"ratio {r['ratio_refit']:.3f}  NCC {r['kernel_ncc']:.3f}", flush=True)
    wall = time.time() - start
    md = ["# Speed shortfall under the photoreceptor's low-pass (eventcv.simulate)", "",
          f"{SENSOR[0]}x{SENSOR[1]}, {1e3 * EXPOSURE:g} ms exposures, default `KernelConfig`; events from `eventcv.simulate` "
          "with the cut-off below and its default noise. Ratio: median over windows of |v_est| / "
          "|v_true| (1 is right). Lag: speed / (2 pi cut-off), the white pixel's delay in px "
          "(darker pixels lag more).", "",
          "| image | path | cut-off, Hz | speed, px/s | lag, px | events | ratio, per-window | ratio, refit | kernel NCC |",
          "|---|---|---|---|---|---|---|---|---|"]
    md += [f"| {r['image']} | {r['path']} | {r['cutoff_hz']:g} | {r['speed_px_per_s']:g} | {r['lag_px']:.2f} | {r['events']:,} | "
           f"{r['ratio_raw']:.3f} | {r['ratio_refit']:.3f} | {r['kernel_ncc']:.3f} |" for r in rows]
    md += ["", f"Delay test: the wave scenes at {DELAY_CUTOFF:g} Hz (white pixel time constant "
           f"{1e3 / (2 * np.pi * DELAY_CUTOFF):.2f} ms) with every event time moved earlier by the shift.", "",
           "| image | speed, px/s | shift, ms | ratio, refit | kernel NCC |", "|---|---|---|---|---|"]
    md += [f"| {r['image']} | {r['speed_px_per_s']:g} | {1e3 * r['shift_s']:.1f} | {r['ratio_refit']:.3f} | "
           f"{r['kernel_ncc']:.3f} |" for r in delays]
    md += ["", "Pixel-lag correction (`KernelConfig(pixel_lag=\"correct\")`, `jaxdeblur/_lag.py`): every "
           "scene above estimated again with each run of a pixel's events moved to its first event; "
           "interval growth: the fraction of growing intervals inside runs, as recorded; gap: Cho with the "
           "estimated kernel minus Cho with the true one, dB."]
    for label, group in (("band-limited pixels (30 to 200 Hz)", [r for r in lag_rows if r["cutoff_hz"] < 1e3]),
                         ("fast pixels (1e5 Hz)", [r for r in lag_rows if r["cutoff_hz"] >= 1e3])):
        gain = np.array([r["gap_correct_db"] - r["gap_off_db"] for r in group])
        if len(gain):
            md.append(f"- {label}: PSNR change {gain.mean():+.2f} dB on average, worst {gain.min():+.2f}, "
                      f"best {gain.max():+.2f} ({len(gain)} scenes).")
    md += ["", "| image | path | cut-off, Hz | speed, px/s | interval growth | NCC off / correct | gap off / correct, dB |",
           "|---|---|---|---|---|---|---|"]
    md += [f"| {r['image']} | {r['path']} | {r['cutoff_hz']:g} | {r['speed_px_per_s']:g} | {r['interval_growth']:.3f} | "
           f"{r['ncc_off']:.3f} / {r['ncc_correct']:.3f} | {r['gap_off_db']:+.2f} / {r['gap_correct_db']:+.2f} |"
           for r in lag_rows]
    stem = "bandwidth_quick" if args.quick else "bandwidth"
    js, mdp = _common.write_results(stem, {"rows": rows, "delays": delays, "pixel_lag": lag_rows}, md, rec, wall)
    print("wrote", js, mdp)


if __name__ == "__main__":
    main()
