"""Cho's flat-region prior (ringing suppression) against the plain prior, with the estimated and
the true kernel, on clean, noisy and saturated frames; PSNR over the whole frame, its textured
regions and its flat regions.

    python benchmarks/flat_prior.py --suite tuning      # choose the setting here
    python benchmarks/flat_prior.py --suite held_out    # then report it here, once
    python benchmarks/flat_prior.py --suite tuning --quick

Per scene (`benchmarks/suites.py`): the kernel is estimated (`KernelConfig()`) and the event edge
map built along its trajectory (`jaxdeblur.event_edge_map`). Three frames: the clean blurred
frame; with DAVIS-like noise (Gaussian sigma 0.01, then 8-bit quantisation); and saturated (the
linear frame times `GAIN`, clipped to [0, 1], then the same noise; its truth is the sharp frame
times `GAIN`, clipped). Each is deconvolved (Cho, defaults) with the estimated and the true
kernel: the plain prior; as the control that separates the flat regions from a plain change of
weight, the plain prior with `lam` doubled; and `Cho(flat_prior=F)` for each weight `F` of
`WEIGHTS`, each threshold rule of `THRESHOLDS` and with or without the event edge map gating the
flat regions (`edges=`: a pixel where events fired is not flat). Regions come from the sharp
truth's local standard deviation over 7 x 7 px: textured at least `TEXTURED`, flat below
`FLAT` (where ringing shows). On the clean frame with the estimated kernel it also times plain
Cho and the variant with the largest weight (steady state, fastest of 3).

The rule that picks the default, fixed before the tuning run: a variant qualifies when, on the
tuning suite, (1) with the true kernel on clean frames its mean change is at least -0.02 dB and
its worst at least -0.1 dB; (2) its mean change in the textured regions is at least -0.05 dB in
every condition (frames x kernel); (3) its mean change over the three estimated-kernel
conditions is at least +0.1 dB. The qualifying variant with the largest (3) becomes the
default; if none qualifies the default stays off (`flat_prior=0`).

Writes `benchmarks/results/flat_prior_<suite>[_quick].json` and `.md`.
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

NOISE = 0.01
GAIN = 1.6
WEIGHTS = (0.001, 0.003, 0.01)
#: Threshold rules: the noise level `n` -> the local standard deviation below which a pixel is flat.
THRESHOLDS = {"shan": lambda n: max(5.0 / 255.0, 3.0 * n), "noise": lambda n: max(1.0 / 255.0, 3.0 * n)}
TEXTURED, FLAT = 0.04, 0.01
CONDITIONS = [(f, k) for f in ("clean", "noisy", "saturated") for k in ("estimated", "true")]
QUICK = {"tuning": ("camera/circle", "brick/spiral", "coffee/shake"),
         "held_out": ("coins/line", "grass/shake", "page/wave")}


def variant(weight: float, rule: str, gated: bool) -> str:
    return f"F={weight:g}, {rule}, {'gated' if gated else 'ungated'}"


VARIANTS = [(w, r, g) for r in THRESHOLDS for g in (True, False) for w in WEIGHTS]


def region_masks(sharp: np.ndarray) -> dict[str, np.ndarray]:
    """Textured and flat pixels of the sharp truth (local standard deviation over 7 x 7 px)."""
    import jax.numpy as jnp

    from jaxdeblur._deconv._cho import local_std

    std = np.asarray(local_std(jnp.asarray(sharp, jnp.float32), jnp.int32(3), 3))
    return {"textured": std >= TEXTURED, "flat": std < FLAT}


def scores(out: np.ndarray, sharp: np.ndarray, masks: dict) -> dict:
    err = (np.asarray(out, np.float64) - sharp) ** 2
    res = {"psnr": float(10 * np.log10(1.0 / max(err.mean(), 1e-20)))}
    for name, m in masks.items():
        res[name] = float(10 * np.log10(1.0 / max(err[m].mean(), 1e-20))) if m.any() else None
    return res


def run_scene(scene: suites.Scene) -> list[dict]:
    sim, events, est, edges, sharp, clean = heldout.estimated_scene(scene)
    rng = np.random.default_rng(scene.seed)
    frames = {"clean": (sharp, clean), "noisy": (sharp, heldout.noisy_8bit(clean, NOISE, rng)),
              "saturated": (np.clip(GAIN * sharp, 0, 1),
                            heldout.noisy_8bit(np.clip(GAIN * clean, 0, 1), NOISE, rng))}
    rows = []
    for frame_name, (truth, blurred) in frames.items():
        masks = region_masks(truth)
        for kernel_name, k in (("estimated", est.kernel), ("true", sim.kernel)):
            noise = estimate_noise(blurred, pad_kernel(check_kernel(k), blurred.shape))
            plain = jd.Cho().resolve(lambda: noise)
            row = {"scene": scene.name, "frame": frame_name, "kernel": kernel_name, "noise": noise,
                   "saturated_fraction": float(np.mean(blurred >= 1.0)),
                   "textured_fraction": float(masks["textured"].mean()), "flat_fraction": float(masks["flat"].mean()),
                   "input": scores(blurred, truth, masks),
                   "plain": scores(jd.deconvolve(blurred, k, method=plain), truth, masks),
                   "lam_x2": scores(jd.deconvolve(blurred, k, method=jd.Cho(lam=2 * plain.lam, sigma=plain.sigma)),
                                    truth, masks)}
            for weight, rule, gated in VARIANTS:
                m = jd.Cho(lam=plain.lam, sigma=plain.sigma, flat_prior=weight,
                           flat_threshold=THRESHOLDS[rule](noise))
                row[variant(weight, rule, gated)] = scores(
                    jd.deconvolve(blurred, k, method=m, edges=edges if gated else None), truth, masks)
            if frame_name == "clean" and kernel_name == "estimated":  # steady state (compiled above)
                row["plain_s"] = _common.fastest(lambda: jd.deconvolve(blurred, k, method=plain), 3)[1]
                row["flat_s"] = _common.fastest(lambda: jd.deconvolve(blurred, k, method=m, edges=edges), 3)[1]
            rows.append(row)
    return rows


def summary(rows: list[dict]) -> dict:
    """Per condition and variant (and the control): mean and worst change of the full-frame
    PSNR against the plain prior, the mean change in the textured and in the flat regions, dB,
    and how many restorations fall below the input."""
    out = {}
    names = ["lam_x2"] + [variant(*v) for v in VARIANTS]
    for frame, kernel in CONDITIONS:
        sel = [r for r in rows if r["frame"] == frame and r["kernel"] == kernel]
        if not sel:
            continue
        cond = {"scenes": len(sel), "plain_below_input": sum(r["plain"]["psnr"] < r["input"]["psnr"] for r in sel)}
        for name in names:
            d = np.array([r[name]["psnr"] - r["plain"]["psnr"] for r in sel])
            region = {}
            for reg in ("textured", "flat"):
                dr = [r[name][reg] - r["plain"][reg] for r in sel if r["plain"][reg] is not None]
                region[reg] = float(np.mean(dr)) if dr else None
            cond[name] = {"mean_db": float(d.mean()), "worst_db": float(d.min()),
                          "textured_mean_db": region["textured"], "flat_mean_db": region["flat"],
                          "below_input": sum(r[name]["psnr"] < r["input"]["psnr"] for r in sel)}
        out[f"{frame}/{kernel}"] = cond
    timed = [r for r in rows if "flat_s" in r]
    if timed:
        out["time"] = {"plain_s_median": float(np.median([r["plain_s"] for r in timed])),
                       "flat_over_plain_median": float(np.median([r["flat_s"] / r["plain_s"] for r in timed]))}
    out["choice"] = choose(out)
    return out


def choose(summ: dict) -> dict:
    """The rule of the module docstring applied to a suite's summary."""
    conds = [f"{f}/{k}" for f, k in CONDITIONS if f"{f}/{k}" in summ]
    estimated = [c for c in conds if c.endswith("/estimated")]
    verdicts = {}
    for v in VARIANTS:
        name = variant(*v)
        ct = summ["clean/true"][name]
        ok_true = ct["mean_db"] >= -0.02 and ct["worst_db"] >= -0.1
        ok_texture = all(summ[c][name]["textured_mean_db"] is None or summ[c][name]["textured_mean_db"] >= -0.05
                         for c in conds)
        gain = float(np.mean([summ[c][name]["mean_db"] for c in estimated]))
        verdicts[name] = {"true_kernel_ok": ok_true, "texture_ok": ok_texture, "estimated_mean_db": gain,
                          "qualifies": ok_true and ok_texture and gain >= 0.1}
    qualified = [n for n, v in verdicts.items() if v["qualifies"]]
    best = max(qualified, key=lambda n: verdicts[n]["estimated_mean_db"]) if qualified else None
    return {"verdicts": verdicts, "chosen": best}


def markdown(suite: str, rows: list[dict], summ: dict) -> list[str]:
    names = ["lam_x2"] + [variant(*v) for v in VARIANTS]
    conds = [c for c in (f"{f}/{k}" for f, k in CONDITIONS) if c in summ]
    lines = [
        f"# Flat-region prior against the plain prior ({suite} suite)",
        "Change against Cho's plain prior, dB, per condition (frames/kernel): full-frame mean / worst; "
        "then the mean change in the truth's textured regions (7 x 7 standard deviation >= "
        f"{TEXTURED:g}) and flat regions (< {FLAT:g}). `lam_x2`: the plain prior with `lam` doubled "
        "(the control). `F`: `Cho(flat_prior=F)`; threshold `shan` = max(5/255, 3 noise), `noise` = "
        "max(1/255, 3 noise); `gated`: with the event edge map.",
        "",
        "| variant | " + " | ".join(conds) + " |",
        "|---|" + "---|" * len(conds),
    ]
    for n in names:
        cells = []
        for c in conds:
            s = summ[c][n]
            tex = "n/a" if s["textured_mean_db"] is None else f"{s['textured_mean_db']:+.2f}"
            flat = "n/a" if s["flat_mean_db"] is None else f"{s['flat_mean_db']:+.2f}"
            cells.append(f"{s['mean_db']:+.2f} / {s['worst_db']:+.2f}; tex {tex}, flat {flat}")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    lines += ["", "Restorations below the input (plain: " + ", ".join(
        f"{c} {summ[c]['plain_below_input']}" for c in conds) + "):", ""]
    lines += ["| variant | " + " | ".join(conds) + " |", "|---|" + "---|" * len(conds)]
    for n in names:
        lines.append(f"| {n} | " + " | ".join(str(summ[c][n]["below_input"]) for c in conds) + " |")
    ch = summ["choice"]
    lines += ["", "The rule (module docstring): "
              + ("no variant qualifies: the default stays off." if ch["chosen"] is None
                 else f"`{ch['chosen']}` qualifies with the largest estimated-kernel gain."), "",
              "| variant | clean/true ok | texture ok | estimated-kernel mean dB | qualifies |", "|---|---|---|---|---|"]
    for n, v in ch["verdicts"].items():
        lines.append(f"| {n} | {v['true_kernel_ok']} | {v['texture_ok']} | {v['estimated_mean_db']:+.2f} | {v['qualifies']} |")
    if "time" in summ:
        t = summ["time"]
        lines += ["", f"Steady-state time (clean frames, estimated kernel, fastest of 3): plain Cho median "
                  f"{t['plain_s_median']:.3f} s; with the flat-region prior {t['flat_over_plain_median']:.2f}x that."]
    lines += ["", "| scene | frames | kernel | input dB | plain dB | lam_x2 | best variant here |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        best = max((variant(*v) for v in VARIANTS), key=lambda n: r[n]["psnr"])
        lines.append(f"| {r['scene']} | {r['frame']} | {r['kernel']} | {r['input']['psnr']:.2f} | {r['plain']['psnr']:.2f} | "
                     f"{r['lam_x2']['psnr'] - r['plain']['psnr']:+.2f} | {best}: {r[best]['psnr'] - r['plain']['psnr']:+.2f} |")
    return lines


def progress(rows: list[dict]) -> str:
    """One scene's line: per condition, plain Cho's PSNR, then each variant's change."""
    return " | ".join(
        f"{r['frame']}/{r['kernel']} plain {r['plain']['psnr']:.2f} x2 {r['lam_x2']['psnr'] - r['plain']['psnr']:+.2f} "
        + " ".join(f"{r[variant(*v)]['psnr'] - r['plain']['psnr']:+.2f}" for v in VARIANTS) for r in rows)


def main() -> None:
    summ = _common.run_suite_benchmark("flat_prior", __doc__, QUICK, run_scene, summary, markdown, progress)
    print(summ["choice"])


if __name__ == "__main__":
    main()
