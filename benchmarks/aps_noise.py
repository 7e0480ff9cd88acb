"""Column offsets of APS frames: how much they cost Cho, and how much removing them recovers.

    python benchmarks/aps_noise.py --suite tuning      # decide here
    python benchmarks/aps_noise.py --suite held_out    # then check here, once
    python benchmarks/aps_noise.py --suite tuning --quick

Per scene (`benchmarks/suites.py`): the kernel is estimated from the events (`KernelConfig()`);
the blurred frame is taken clean, with Gaussian noise 0.01 and 8-bit quantisation (no column
offsets), and through the DAVIS-like APS model `jaxdeblur.ApsNoise()` (shot, read, per-pixel
and per-column fixed pattern, 8 bits; seeded by the scene). Each frame is deconvolved (Cho,
defaults) with the estimated and with the true kernel: as it is, after
`remove_column_offsets(frame, estimate_column_offsets(frame))`, that corrected frame again with
Cho's event edge prior at the tuned strength (`EDGE_PRIOR`, the map along the estimated
trajectory: both options together), and (APS frames) after removing the true column offsets
(the oracle). Also counted: restorations below the frame's own PSNR.

Writes `benchmarks/results/aps_noise_<suite>[_quick].json` and `.md`.
"""

import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402
import heldout  # noqa: E402
import suites  # noqa: E402

import jaxdeblur as jd  # noqa: E402

QUICK = {"tuning": ("camera/circle", "brick/spiral", "coffee/shake"),
         "held_out": ("coins/line", "grass/shake", "page/wave")}
GAUSSIAN = 0.01
EDGE_PRIOR = 1.0  # docs/calibration.md#event-edge-prior
FRAMES = ("clean", "gaussian", "aps")


def run_scene(scene: suites.Scene) -> list[dict]:
    sim, events = heldout.build(scene)
    est = jd.estimate_kernel(events, sim.t_begin, sim.t_end)
    edges = jd.event_edge_map(events, est.trajectory.times, est.trajectory.displacements, sim.t_begin, sim.t_end)
    sharp, clean = heldout.grey(sim.sharp), heldout.grey(sim.blurred)
    rng = np.random.default_rng(scene.seed)
    gaussian = heldout.noisy_8bit(clean, GAUSSIAN, rng)
    model = jd.ApsNoise()
    pattern = model.fixed_pattern(clean.shape, rng)
    aps = model.apply(clean, pattern, rng)
    true_columns = pattern[1].mean(axis=0) - np.median(pattern[1].mean(axis=0))
    rows = []
    for frame_name, frame in zip(FRAMES, (clean, gaussian, aps)):
        start = time.perf_counter()
        offsets = jd.estimate_column_offsets(frame)
        t_est = time.perf_counter() - start
        versions = {"as_is": frame, "corrected": jd.remove_column_offsets(frame, offsets)}
        if frame_name == "aps":
            versions["oracle"] = jd.remove_column_offsets(frame, true_columns)
        for kernel_name, k in (("estimated", est.kernel), ("true", sim.kernel)):
            row = {"scene": scene.name, "frame": frame_name, "kernel": kernel_name,
                   "input_psnr": jd.psnr(sharp, frame), "offsets_rms": float(np.std(offsets)),
                   "estimate_s": t_est}
            if frame_name == "aps":
                row["offsets_error_rms"] = float(np.sqrt(np.mean((offsets - true_columns) ** 2)))
                row["true_offsets_rms"] = float(np.std(true_columns))
            for name, img in versions.items():
                row[f"{name}_psnr"] = jd.psnr(sharp, np.asarray(jd.deconvolve(img, k)))
            row["corrected_edge_psnr"] = jd.psnr(sharp, np.asarray(jd.deconvolve(
                versions["corrected"], k, method=jd.Cho(edge_prior=EDGE_PRIOR), edges=edges)))
            rows.append(row)
    return rows


def summary(rows: list[dict]) -> dict:
    """Per condition (frame, kernel): the correction's PSNR change against the frame as it is
    (median, mean, worst over the scenes, dB), and the oracle's."""
    out = {}
    for frame in FRAMES:
        for kernel in ("estimated", "true"):
            sel = [r for r in rows if r["frame"] == frame and r["kernel"] == kernel]
            if not sel:
                continue
            d = np.array([r["corrected_psnr"] - r["as_is_psnr"] for r in sel])
            both = np.array([r["corrected_edge_psnr"] - r["as_is_psnr"] for r in sel])
            cond = {"scenes": len(sel), "median_db": float(np.median(d)), "mean_db": float(np.mean(d)),
                    "worst_db": float(d.min()), "offsets_rms_median": float(np.median([r["offsets_rms"] for r in sel])),
                    "with_edge_prior_mean_db": float(np.mean(both)), "with_edge_prior_worst_db": float(both.min()),
                    "below_input": {key: sum(r[f"{key}_psnr"] < r["input_psnr"] for r in sel)
                                    for key in ("as_is", "corrected", "corrected_edge")}}
            if frame == "aps":
                o = np.array([r["oracle_psnr"] - r["as_is_psnr"] for r in sel])
                cond.update(oracle_mean_db=float(np.mean(o)),
                            offsets_error_rms_median=float(np.median([r["offsets_error_rms"] for r in sel])),
                            true_offsets_rms_median=float(np.median([r["true_offsets_rms"] for r in sel])))
            out[f"{frame}/{kernel}"] = cond
    out["estimate_s_median"] = float(np.median([r["estimate_s"] for r in rows]))
    return out


def markdown(suite: str, rows: list[dict], summ: dict) -> list[str]:
    lines = [
        f"# Column offsets of APS frames ({suite} suite)",
        "Cho after `remove_column_offsets(frame, estimate_column_offsets(frame))` against the frame "
        "as it is: PSNR change, dB. Oracle: the true column offsets removed. Both: the corrected "
        f"frame with the event edge prior (`edge_prior={EDGE_PRIOR:g}`). Below input: restorations "
        "whose PSNR is below the frame's (as is / corrected / both).",
        "",
        "| frames / kernel | scenes | median | mean | worst | both: mean / worst | oracle mean | below input | estimated offsets rms | their error rms (true rms) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, c in summ.items():
        if not isinstance(c, dict):
            continue
        oracle = f"{c['oracle_mean_db']:+.2f}" if "oracle_mean_db" in c else ""
        err = (f"{c['offsets_error_rms_median']:.4f} ({c['true_offsets_rms_median']:.4f})"
               if "offsets_error_rms_median" in c else "")
        below = " / ".join(str(c["below_input"][k]) for k in ("as_is", "corrected", "corrected_edge"))
        lines.append(f"| {name} | {c['scenes']} | {c['median_db']:+.2f} | {c['mean_db']:+.2f} | "
                     f"{c['worst_db']:+.2f} | {c['with_edge_prior_mean_db']:+.2f} / {c['with_edge_prior_worst_db']:+.2f} | "
                     f"{oracle} | {below} | {c['offsets_rms_median']:.4f} | {err} |")
    lines += ["", f"Estimating the offsets: median {1e3 * summ['estimate_s_median']:.1f} ms per frame.", "",
              "| scene | frames | kernel | input dB | as is dB | corrected dB | both dB | oracle dB |",
              "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        oracle = f"{r['oracle_psnr']:.2f}" if "oracle_psnr" in r else ""
        lines.append(f"| {r['scene']} | {r['frame']} | {r['kernel']} | {r['input_psnr']:.2f} | "
                     f"{r['as_is_psnr']:.2f} | {r['corrected_psnr']:.2f} | {r['corrected_edge_psnr']:.2f} | {oracle} |")
    return lines


def progress(rows: list[dict]) -> str:
    """One scene's line: per condition, the PSNR as is and corrected (and with the true offsets)."""
    return " | ".join(
        f"{r['frame']}/{r['kernel']} {r['as_is_psnr']:.2f} -> {r['corrected_psnr']:.2f}"
        + (f" (oracle {r['oracle_psnr']:.2f})" if "oracle_psnr" in r else "") for r in rows)


def main() -> None:
    summ = _common.run_suite_benchmark("aps_noise", __doc__, QUICK, run_scene, summary, markdown, progress)
    print(summ)


if __name__ == "__main__":
    main()
