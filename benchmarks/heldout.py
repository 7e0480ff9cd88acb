"""Kernel estimation against the true kernel on a fixed suite (`benchmarks/suites.py`).

    python benchmarks/heldout.py                       # the held-out suite (32 scenes)
    python benchmarks/heldout.py --suite tuning        # Table 1's 9 + the refit's 18
    python benchmarks/heldout.py --suite tuning_shake  # violent shake on the tuning images (6)
    python benchmarks/heldout.py --suite tuning_eventcv  # eventcv's pixel, tuning images (8)
    python benchmarks/heldout.py --suite tuning_edges  # violent shake of sharp-edged images (4)
    python benchmarks/heldout.py --quick               # a few scenes of the suite
    python benchmarks/heldout.py --trajectory joint    # KernelConfig(trajectory="joint")
    python benchmarks/heldout.py --pixel-lag correct   # KernelConfig(pixel_lag="correct")

Per scene, through the public API (`jaxdeblur.estimate_kernel` with the default `KernelConfig`,
then `jaxdeblur.deconvolve(..., method="cho")`): the input's PSNR, ours (PSNR dB / SSIM), the
oracle (the same Cho deconvolution with the simulator's true kernel), ours minus the oracle, the
kernel NCC against the true kernel and the median per-window velocity error. Summary: median gap
(ours minus oracle, dB: negative when ours is worse), fraction of scenes within 1 dB of the
oracle, worst gap, median NCC. Grey frames, full frame.

Writes `benchmarks/results/heldout_<suite>[_<trajectory>][_lag_<mode>][_quick].json` and `.md`
(no trajectory suffix for the default route, "paper"; no lag suffix for `pixel_lag="off"`).
"""

import argparse
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402
import suites  # noqa: E402

import jaxdeblur as jd  # noqa: E402

# The camera Table 1 uses (band-limited, 0.5 px optics), so both suites share one camera.
CAMERA = dict(render="bandlimited", optical_blur=0.5)
MARGIN = 0.25  # simulated span beyond the exposure, in exposures (the simulator's default)


def source(name: str) -> np.ndarray:
    """A scikit-image sample as stored (uint8 or bool, grey or RGB; an alpha channel dropped)."""
    import skimage.data

    img = getattr(skimage.data, name)()
    return img[..., :3] if img.ndim == 3 else img


def grey(img: np.ndarray) -> np.ndarray:
    """The channel mean (as benchmarks/table1.py scores frames)."""
    return img if img.ndim == 2 else img.mean(axis=2)


def shake_path(shake: suites.Shake, blur_length: float, src_shape: tuple[int, int]):
    """The window centre `f(s) -> (cx, cy)` (source px) of a `Shake`, path length `blur_length`
    over `s` in [0, 1], centred in the source."""
    rng = np.random.default_rng(shake.seed)
    freq = rng.uniform(*shake.cycles, size=(2, shake.modes))
    phase = rng.uniform(0, 2 * np.pi, size=(2, shake.modes))
    amp = rng.uniform(0.3, 1.0, size=(2, shake.modes)) / freq  # similar speed per mode
    drift = rng.normal(size=2)

    def raw(s):
        s = np.asarray(s, np.float64)[..., None]
        wave = (amp * np.sin(2 * np.pi * freq * s[..., None, :] + phase)).sum(-1)  # [..., 2]
        return wave + shake.drift * drift * np.sum(amp, 1) * s

    grid = np.linspace(0.0, 1.0, 4001)
    d = raw(grid)
    length = np.sum(np.linalg.norm(np.diff(d, axis=0), axis=1))
    scale = blur_length / length
    centre = raw(0.5)
    h, w = src_shape

    def path(s):
        p = (raw(s) - centre) * scale
        return p[..., 0] + w / 2.0, p[..., 1] + h / 2.0

    return path


def noisy_8bit(clean: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """`clean` with Gaussian noise of std `sigma`, clipped to `[0, 1]` and quantised to 8 bits."""
    return np.round(np.clip(clean + sigma * rng.standard_normal(clean.shape), 0, 1) * 255) / 255


def fit_source(img: np.ndarray, scene: suites.Scene) -> np.ndarray:
    """Upscale a source too small for the sensor and its path (a callable path is used as given)."""
    import cv2

    w, h = scene.sensor_size
    need = max((w + 2.5 * scene.blur_length + 16) / img.shape[1],
               (h + 2.5 * scene.blur_length + 16) / img.shape[0])
    img = img.astype(np.float32) / 255.0 if img.dtype == np.uint8 else img.astype(np.float32)
    if need <= 1.0:
        return img
    return np.clip(cv2.resize(img, None, fx=need, fy=need, interpolation=cv2.INTER_CUBIC), 0.0, 1.0)


def thin(events: jd.Events, n: int, seed: int) -> jd.Events:
    """A seeded uniform subset of `n` events (all when there are fewer)."""
    if n >= len(events):
        return events
    keep = np.sort(np.random.default_rng(seed).choice(len(events), size=n, replace=False))
    return jd.Events(events.x[keep], events.y[keep], events.t[keep], events.p[keep],
                     events.sensor_size, source="thinned")


def eventcv_events(sim, scene: suites.Scene, **pixel) -> jd.Events:
    """Events from `eventcv.simulate` (its default pixel model and noise, or the settings in
    `pixel`, e.g. `cutoff_hz`) on the simulation's own noise-free sub-frames over the simulated
    span, so that jaxdeblur's ground truth holds."""
    import eventcv

    t0 = sim.t_begin - MARGIN * scene.exposure
    t1 = sim.t_end + MARGIN * scene.exposure
    grid = np.linspace(t0, t1, 2001)
    steps = np.linalg.norm(np.diff(sim.displacement(grid), axis=0), axis=1)
    n = int(np.ceil(steps.sum() / 0.25)) + 1  # <= 0.25 px of motion between frames
    times = np.linspace(t0 + 1e-9, t1 - 1e-9, max(n, 16))
    frames = np.stack([np.clip(grey(sim.frame_at(float(t))), 0, 1) for t in times])
    stream = eventcv.simulate(frames, fps=1.0 / (times[1] - times[0]), seed=scene.seed, **pixel)
    a = stream.numpy()  # [n, 4] x, y, t (us from the first frame), p
    return jd.Events(a[:, 0].astype(np.int32), a[:, 1].astype(np.int32), times[0] + a[:, 2] * 1e-6,
                     np.where(a[:, 3] > 0, 1, -1).astype(np.int8), scene.sensor_size, source="eventcv")


def build(scene: suites.Scene, photoreceptor_hz: float | None = None, **pixel):
    """`(sim, events)`: the jaxdeblur simulation (frames and truth) and the events to estimate from
    (`photoreceptor_hz`: jaxdeblur's photoreceptor, `jd.simulate`'s; `pixel`: `eventcv.simulate`
    settings for an eventcv scene)."""
    img, path = source(scene.image), scene.path  # a built-in path scales and centres itself
    if isinstance(path, suites.Shake):
        img = fit_source(img, scene)
        path = shake_path(path, scene.blur_length, img.shape[:2])
    threshold = scene.contrast_threshold if scene.simulator == "jaxdeblur" else 2.0  # few ESIM events
    sim = jd.simulate(img, path, sensor_size=scene.sensor_size, exposure=scene.exposure,
                      blur_length=scene.blur_length, margin=MARGIN, contrast_threshold=threshold,
                      threshold_sigma=scene.threshold_sigma, background_rate=scene.background_rate,
                      photoreceptor_hz=photoreceptor_hz, seed=scene.seed, **CAMERA)
    events = eventcv_events(sim, scene, **pixel) if scene.simulator == "eventcv" else sim.events
    if scene.events:  # the count is per exposure: scale it to the simulated span
        n_exp = max(len(events.time_slice(sim.t_begin, sim.t_end)), 1)
        events = thin(events, round(scene.events * len(events) / n_exp), scene.seed)
    return sim, events


def estimated_scene(scene: suites.Scene):
    """`(sim, events, est, edges, sharp, blurred)`: `build`'s simulation and events, the default
    estimate from them, its event edge map (`jd.event_edge_map`) and the sharp and blurred
    frames in grey: what the deconvolution benchmarks start from."""
    sim, events = build(scene)
    est = jd.estimate_kernel(events, sim.t_begin, sim.t_end)
    edges = jd.event_edge_map(events, est.trajectory.times, est.trajectory.displacements,
                              sim.t_begin, sim.t_end)
    return sim, events, est, edges, grey(sim.sharp), grey(sim.blurred)


def run_scene(scene: suites.Scene, trajectory: str = "paper", motion: str = "translation",
              pixel_lag: str = "off") -> dict:
    from jaxdeblur._select import estimate_with_motion

    start = time.perf_counter()
    sim, events = build(scene)
    t_sim = time.perf_counter() - start
    start = time.perf_counter()
    est, selection = estimate_with_motion(events, sim.t_begin, sim.t_end, motion=motion,
                                          config=jd.KernelConfig(trajectory=trajectory, pixel_lag=pixel_lag))
    t_est = time.perf_counter() - start
    sharp, blurred = grey(sim.sharp), grey(sim.blurred)

    def restored(estimate):  # with a kernel field where a spatially varying model was chosen
        if estimate.field is not None:
            return jd.deconvolve_field(blurred, estimate.field)
        return np.asarray(jd.deconvolve(blurred, estimate.kernel, method="cho"))

    ours = restored(est)
    oracle = np.asarray(jd.deconvolve(blurred, sim.kernel, method="cho"))
    truth = sim.velocity(est.window_times)
    err = np.linalg.norm(est.velocities - truth, axis=1) / np.maximum(np.linalg.norm(truth, axis=1), 1e-9)
    row = {
        "scene": scene.name, "simulator": scene.simulator,
        "sensor_size": list(scene.sensor_size), "exposure_s": scene.exposure,
        "blur_length_px": scene.blur_length,
        "events": int(len(events.time_slice(sim.t_begin, sim.t_end))),
        "input_psnr": jd.psnr(sharp, blurred),
        "ours_psnr": jd.psnr(sharp, ours), "ours_ssim": jd.ssim(sharp, ours),
        "oracle_psnr": jd.psnr(sharp, oracle), "oracle_ssim": jd.ssim(sharp, oracle),
        "kernel_ncc": jd.kernel_ncc(est.kernel, sim.kernel),
        "velocity_error_median": float(np.median(err)),
        "results": sorted(set(est.result_names)),
        "simulate_s": t_sim, "estimate_s": t_est, "trajectory": trajectory, "motion": motion,
        "pixel_lag": est.to_report().get("pixel_lag"),
    }
    if selection is not None:
        row["motion_selection"] = selection.to_report()
    if est.joint is not None:
        row["joint"] = {k: est.joint.to_report()[k] for k in
                        ("n_control", "control_reason", "contrast_start", "contrast_fit", "kept", "lag_check_gain")}
        # The per-window route's kernel of the same run (the joint fit's start).
        start = np.asarray(jd.deconvolve(blurred, est.joint.start_kernel, method="cho"))
        row["joint"]["start_gap_db"] = jd.psnr(sharp, start) - row["oracle_psnr"]
        row["joint"]["start_ncc"] = jd.kernel_ncc(est.joint.start_kernel, sim.kernel)
    row["gap_db"] = row["ours_psnr"] - row["oracle_psnr"]
    if row["pixel_lag"]:
        # The same scene without the correction.
        plain, _ = estimate_with_motion(events, sim.t_begin, sim.t_end, motion=motion,
                                        config=jd.KernelConfig(trajectory=trajectory))
        row["pixel_lag"]["gap_off_db"] = jd.psnr(sharp, restored(plain)) - row["oracle_psnr"]
        row["pixel_lag"]["ncc_off"] = jd.kernel_ncc(plain.kernel, sim.kernel)
    return row


def summarise(rows: list[dict]) -> dict:
    gap = np.array([r["gap_db"] for r in rows])
    return {
        "scenes": len(rows),
        "median_gap_db": float(np.median(gap)),
        "within_1db": float(np.mean(gap >= -1.0)),
        "within_1db_count": int(np.sum(gap >= -1.0)),
        "worst_gap_db": float(gap.min()),
        "worst_scene": rows[int(np.argmin(gap))]["scene"],
        "median_ncc": float(np.median([r["kernel_ncc"] for r in rows])),
        "median_velocity_error": float(np.median([r["velocity_error_median"] for r in rows])),
    }


def markdown(suite: str, rows: list[dict], summary: dict) -> list[str]:
    title = {"held_out": "Held-out suite", "tuning": "Tuning suite", "tuning_eventcv": "Band-limited tuning suite",
             "tuning_shake": "Shake tuning suite", "tuning_edges": "Sharp-edge shake tuning suite"}[suite]
    lines = [
        f"# {title}: kernel estimation against the true kernel",
        "Scenes: `benchmarks/suites.py` (`" + suite.upper() + "`). `KernelConfig(trajectory="
        + repr(rows[0].get("trajectory", "paper") if rows else "paper")
        + (f", pixel_lag={lag['mode']!r}" if (lag := rows and rows[0].get("pixel_lag")) else "") + ")`, Cho "
        "deconvolution; oracle = the same deconvolution with the true kernel; gap = ours minus "
        "oracle (negative: ours is worse). Grey, full frame.",
        "",
        f"Median gap {summary['median_gap_db']:+.2f} dB; within 1 dB of the oracle on "
        f"{summary['within_1db_count']} of {summary['scenes']} scenes ({100 * summary['within_1db']:.0f} %); "
        f"worst gap {summary['worst_gap_db']:+.2f} dB ({summary['worst_scene']}); median kernel NCC "
        f"{summary['median_ncc']:.3f}; median velocity error {100 * summary['median_velocity_error']:.1f} %.",
        "",
        "| scene | simulator | sensor | events | input dB | ours dB / SSIM | oracle dB | gap dB | kernel NCC | velocity error |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['scene']} | {r['simulator']} | {r['sensor_size'][0]}x{r['sensor_size'][1]} | "
            f"{r['events']:,} | {r['input_psnr']:.2f} | {r['ours_psnr']:.2f} / {r['ours_ssim']:.3f} | "
            f"{r['oracle_psnr']:.2f} | {r['gap_db']:+.2f} | {r['kernel_ncc']:.3f} | "
            f"{100 * r['velocity_error_median']:.1f} % |")
    lagged = [r for r in rows if r.get("pixel_lag")]
    if lagged:
        change = [r["gap_db"] - r["pixel_lag"]["gap_off_db"] for r in lagged]
        lines += ["", f"Pixel lag: every scene also without the correction (off); gap change with it mean "
                  f"{np.mean(change):+.2f} dB, worst {min(change):+.2f}, best {max(change):+.2f}; interval growth: "
                  "`_lag.interval_growth` of the exposure's events as recorded.", "",
                  "| scene | interval growth | gap off / on, dB | NCC off / on |", "|---|---|---|---|"]
        lines += [f"| {r['scene']} | {r['pixel_lag']['interval_growth']:.3f} | {r['pixel_lag']['gap_off_db']:+.2f} / "
                  f"{r['gap_db']:+.2f} | {r['pixel_lag']['ncc_off']:.3f} / {r['kernel_ncc']:.3f} |" for r in lagged]
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", choices=sorted(suites.SUITES), default="held_out")
    ap.add_argument("--quick", action="store_true", help="a few scenes of the suite")
    ap.add_argument("--scene", action="append", default=[], help="only these scenes (by name)")
    ap.add_argument("--trajectory", choices=("paper", "joint"), default="paper",
                    help="KernelConfig(trajectory=...) (default paper)")
    ap.add_argument("--motion", choices=("translation", "rotation", "affine", "auto"), default="translation",
                    help="DeblurConfig(motion=...) (default translation); a field is deconvolved by filter flow")
    ap.add_argument("--pixel-lag", choices=("off", "correct"), default="off",
                    help="KernelConfig(pixel_lag=...) (default off)")
    args = ap.parse_args()
    suites._check()
    rec = _common.record()
    chosen = suites.SUITES[args.suite]
    names = set(args.scene) or (set(suites.QUICK[args.suite]) if args.quick else None)
    if names:
        chosen = tuple(s for s in chosen if s.name in names)
    start = time.perf_counter()
    rows = []
    for scene in chosen:
        row = run_scene(scene, args.trajectory, args.motion, args.pixel_lag)
        rows.append(row)
        print(f"{row['scene']:34s} {row['events']:>9,} ev  input {row['input_psnr']:5.2f}  ours "
              f"{row['ours_psnr']:5.2f}  oracle {row['oracle_psnr']:5.2f}  gap {row['gap_db']:+6.2f}  "
              f"NCC {row['kernel_ncc']:.3f}  v.err {100 * row['velocity_error_median']:5.1f} %"
              + (f"  K {row['joint']['n_control']} C {row['joint']['contrast_start']:.3f}->"
                 f"{row['joint']['contrast_fit']:.3f} {'kept' if row['joint']['kept'] else 'not kept'}"
                 f"  paper gap {row['joint']['start_gap_db']:+.2f} NCC {row['joint']['start_ncc']:.3f}"
                 if "joint" in row else ""), flush=True)
    summary = summarise(rows)
    stem = (f"heldout_{args.suite}" + ("" if args.trajectory == "paper" else f"_{args.trajectory}")
            + ("" if args.motion == "translation" else f"_{args.motion}")
            + ("" if args.pixel_lag == "off" else f"_lag_{args.pixel_lag}")
            + ("_quick" if args.quick or args.scene else ""))
    paths = _common.write_results(stem, {"suite": args.suite, "summary": summary, "scenes": rows},
                                  markdown(args.suite, rows, summary), rec, time.perf_counter() - start)
    print(summary)
    print("wrote", *paths)


if __name__ == "__main__":
    main()
