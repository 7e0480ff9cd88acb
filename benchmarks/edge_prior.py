"""Cho's event edge prior against the plain prior, with the estimated and the true kernel.

    python benchmarks/edge_prior.py --suite tuning      # choose the strength here
    python benchmarks/edge_prior.py --suite held_out    # then report it here, once
    python benchmarks/edge_prior.py --suite tuning --quick

Per scene (`benchmarks/suites.py`): the kernel is estimated (`KernelConfig()`), the edge map is
built from the events along the estimated trajectory (`jaxdeblur.event_edge_map`, its
defaults), and the blurred frame is deconvolved (Cho, defaults) clean and with DAVIS-like frame
noise (Gaussian sigma 0.01, then 8-bit quantisation), with the estimated and with the true
kernel: the plain prior, `Cho(edge_prior=beta)` for each `beta` of `BETAS`, and, as the control
that separates the edge map from a plain change of weight, the plain prior with `lam` times
`1 + beta` (the edge prior's factor where no event fired). On the clean frames with the
estimated kernel it also times both solves and the edge map (steady state).

Writes `benchmarks/results/edge_prior_<suite>[_quick].json` and `.md`.
"""

import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402
import heldout  # noqa: E402
import suites  # noqa: E402

import jaxdeblur as jd  # noqa: E402
from jaxdeblur._deconv import check_kernel, estimate_noise, pad_kernel  # noqa: E402

BETAS = (0.5, 1.0, 2.0, 4.0)
NOISE = 0.01
QUICK = {"tuning": ("camera/circle", "brick/spiral", "coffee/shake"),
         "held_out": ("coins/line", "grass/shake", "page/wave")}


def run_scene(scene: suites.Scene) -> list[dict]:
    sim, events, est, edges, sharp, clean = heldout.estimated_scene(scene)
    rng = np.random.default_rng(scene.seed)
    noisy = heldout.noisy_8bit(clean, NOISE, rng)
    rows = []
    for frame_name, blurred in (("clean", clean), ("noisy", noisy)):
        p_in = jd.psnr(sharp, blurred)
        for kernel_name, k in (("estimated", est.kernel), ("true", sim.kernel)):
            plain = jd.Cho().resolve(lambda: estimate_noise(blurred, pad_kernel(check_kernel(k), blurred.shape)))
            row = {"scene": scene.name, "frame": frame_name, "kernel": kernel_name, "input_psnr": p_in,
                   "edge_mean": float(edges.mean()),
                   "plain_psnr": jd.psnr(sharp, np.asarray(jd.deconvolve(blurred, k, method=plain)))}
            for beta in BETAS:
                edge = jd.Cho(lam=plain.lam, sigma=plain.sigma, edge_prior=beta)
                row[f"edge_{beta:g}"] = jd.psnr(sharp, np.asarray(jd.deconvolve(blurred, k, method=edge, edges=edges)))
                more = jd.Cho(lam=plain.lam * (1.0 + beta), sigma=plain.sigma)
                row[f"lam_x{1 + beta:g}"] = jd.psnr(sharp, np.asarray(jd.deconvolve(blurred, k, method=more)))
            if frame_name == "clean" and kernel_name == "estimated":  # steady-state times (compiled above)
                row["plain_s"] = _common.fastest(lambda: jd.deconvolve(blurred, k, method=plain), 3)[1]
                row["edge_s"] = _common.fastest(lambda: jd.deconvolve(blurred, k, method=edge, edges=edges), 3)[1]
                row["edge_map_s"] = _common.fastest(lambda: jd.event_edge_map(
                    events, est.trajectory.times, est.trajectory.displacements, sim.t_begin, sim.t_end), 3)[1]
            rows.append(row)
    return rows


def summary(rows: list[dict]) -> dict:
    """Per condition (frame, kernel): median and worst PSNR change against the plain prior, dB,
    for each strength and its control, and how many restorations fall below the input."""
    out = {}
    for frame in ("clean", "noisy"):
        for kernel in ("estimated", "true"):
            sel = [r for r in rows if r["frame"] == frame and r["kernel"] == kernel]
            if not sel:
                continue
            cond = {"scenes": len(sel),
                    "plain_below_input": sum(r["plain_psnr"] < r["input_psnr"] for r in sel)}
            for beta in BETAS:
                for key in (f"edge_{beta:g}", f"lam_x{1 + beta:g}"):
                    d = np.array([r[key] - r["plain_psnr"] for r in sel])
                    cond[key] = {"median_db": float(np.median(d)), "mean_db": float(np.mean(d)),
                                 "worst_db": float(d.min()),
                                 "below_input": sum(r[key] < r["input_psnr"] for r in sel)}
            out[f"{frame}/{kernel}"] = cond
    timed_rows = [r for r in rows if "edge_s" in r]
    if timed_rows:
        out["time"] = {"plain_s_median": float(np.median([r["plain_s"] for r in timed_rows])),
                       "edge_over_plain_median": float(np.median([r["edge_s"] / r["plain_s"] for r in timed_rows])),
                       "edge_map_s_median": float(np.median([r["edge_map_s"] for r in timed_rows]))}
    return out


def markdown(suite: str, rows: list[dict], summ: dict) -> list[str]:
    keys = [k for b in BETAS for k in (f"edge_{b:g}", f"lam_x{1 + b:g}")]
    lines = [
        f"# Event edge prior against the plain prior ({suite} suite)",
        "PSNR change against Cho's plain prior, dB: median / mean / worst over the scenes. "
        "`edge_b`: `Cho(edge_prior=b)` with the event edge map; `lam_xF`: the plain prior with "
        "`lam` times F = 1 + b (the control).",
        "",
        "| frames / kernel | scenes | " + " | ".join(keys) + " |",
        "|---|---|" + "---|" * len(keys),
    ]
    for name, c in summ.items():
        if name == "time":
            continue
        cells = [f"{c[k]['median_db']:+.2f} / {c[k]['mean_db']:+.2f} / {c[k]['worst_db']:+.2f}" for k in keys]
        lines.append(f"| {name} | {c['scenes']} | " + " | ".join(cells) + " |")
    if "time" in summ:
        t = summ["time"]
        lines += ["", f"Steady-state time (clean frames, estimated kernel, fastest of 3): plain Cho median "
                  f"{t['plain_s_median']:.3f} s; with the edge prior {t['edge_over_plain_median']:.2f}x that; "
                  f"the edge map {1e3 * t['edge_map_s_median']:.0f} ms."]
    lines += ["", "| scene | frames | kernel | input dB | plain dB | " + " | ".join(keys) + " |",
              "|---|---|---|---|---|" + "---|" * len(keys)]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['frame']} | {r['kernel']} | {r['input_psnr']:.2f} | "
                     f"{r['plain_psnr']:.2f} | " + " | ".join(f"{r[k] - r['plain_psnr']:+.2f}" for k in keys) + " |")
    return lines


def progress(rows: list[dict]) -> str:
    """One scene's line: per condition, plain Cho's PSNR, then each strength's change (its control's)."""
    return " | ".join(
        f"{r['frame']}/{r['kernel']} plain {r['plain_psnr']:.2f} " + " ".join(
            f"b{b:g} {r[f'edge_{b:g}'] - r['plain_psnr']:+.2f} ({r[f'lam_x{1 + b:g}'] - r['plain_psnr']:+.2f})"
            for b in BETAS) for r in rows)


def main() -> None:
    summ = _common.run_suite_benchmark("edge_prior", __doc__, QUICK, run_scene, summary, markdown, progress)
    print(summ)


if __name__ == "__main__":
    main()
