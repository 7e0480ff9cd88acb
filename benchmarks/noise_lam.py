"""Cho's noise rule (`lam` from the frame's estimated noise) on the scene suites: how far each
noise level's `lam` is from the best one, with estimated and true kernels.

    python benchmarks/noise_lam.py --suite tuning      # choose the table here
    python benchmarks/noise_lam.py --suite held_out --reference-only  # then check it here, once
    python benchmarks/noise_lam.py --suite tuning --quick

Per scene (`benchmarks/suites.py`): the kernel is estimated from the events (`KernelConfig()`);
the blurred frame is taken clean (float), quantised to 8 bits, with Gaussian noise of std
0.0025, 0.005, 0.01 and 0.02 then 8 bits (seeded by the scene and the level), and through the
DAVIS-like APS model `jaxdeblur.ApsNoise()`. Each frame is deconvolved with Cho (its other
settings the defaults, `sigma` from the noise) with the estimated and with the true kernel, at
`lam = m * REFERENCE rule(estimated noise)` for each multiplier `m` in `MULTIPLIERS`, and with
the package's own default (`Cho()`: whatever `_noise.CHO_LAM` is at the commit that runs).

`REFERENCE` is the rule the package had before this benchmark recalibrated it, kept here so
that every run compares against the same baseline. The selection rule (fixed before the tuning
run) is in docs/calibration.md#noise-adaptive-regularisation; `choose` applies it.

Writes `benchmarks/results/noise_lam_<suite>[_quick].json` and `.md`.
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
from jaxdeblur._deconv import _noise  # noqa: E402

QUICK = {"tuning": ("camera/circle", "brick/spiral", "coffee/shake"),
         "held_out": ("coins/line", "grass/shake", "page/wave")}
# The package's CHO_LAM before the recalibration (commit d71b6f9).
REFERENCE = ((0.0003, 5e-5), (0.0012, 1e-4), (0.0028, 5e-4), (0.0052, 1e-3), (0.0101, 2e-3),
             (0.0199, 5e-3))
MULTIPLIERS = (0.5, 0.7, 1.0, 1.4, 2.0, 2.8, 4.0, 5.6, 8.0)
GAUSSIAN = {"8bit": 0.0, "g0.0025": 0.0025, "g0.005": 0.005, "g0.01": 0.01, "g0.02": 0.02}
LEVELS = ("clean", *GAUSSIAN, "aps")
# The rule's tolerances (docs/calibration.md#noise-adaptive-regularisation).
CLEAN_LEVELS = ("clean", "8bit")  # no loss beyond CLEAN_TOLERANCE with the true kernel
CLEAN_TOLERANCE = 0.1
NOISY_TOLERANCE = 0.3  # noisy levels: the worst restoration, either kernel, against m = 1
# A lead, not the package's rule: log2 m = a + b * attenuated(kernel), fitted per level by least
# squares to the tuning run's best m per restoration (888ab7a; R^2 0.55 to 0.67) and frozen
# here before any held-out run. `lead` evaluates it by interpolating each restoration's PSNR
# in log2 m between the grid points (docs/calibration.md#noise-adaptive-regularisation).
LEAD = {"clean": (3.65, -5.68), "8bit": (3.24, -4.41), "g0.0025": (2.03, -3.98), "g0.005": (1.71, -3.28),
        "g0.01": (1.68, -2.53), "g0.02": (1.49, -2.12), "aps": (2.04, -2.22)}
ATTENUATION = 0.05


def attenuated(kernel: np.ndarray, shape: tuple[int, int]) -> float:
    """Fraction of the frame's DFT grid (`rfft2` half-plane) where the kernel's `|K| < 0.05`."""
    padded = np.zeros(shape)
    padded[: kernel.shape[0], : kernel.shape[1]] = kernel / kernel.sum()
    return float(np.mean(np.abs(np.fft.rfft2(padded)) < ATTENUATION))


def frames(scene: suites.Scene, clean: np.ndarray) -> dict[str, np.ndarray]:
    """The scene's blurred frame at every noise level (each level its own seeded draw)."""
    out = {"clean": clean}
    for k, (name, sigma) in enumerate(GAUSSIAN.items()):
        out[name] = heldout.noisy_8bit(clean, sigma, np.random.default_rng([scene.seed, k]))
    rng = np.random.default_rng([scene.seed, len(GAUSSIAN)])
    model = jd.ApsNoise()
    out["aps"] = model.apply(clean, model.fixed_pattern(clean.shape, rng), rng)
    return out


def run_scene(scene: suites.Scene, multipliers: tuple[float, ...]) -> list[dict]:
    sim, events = heldout.build(scene)
    est = jd.estimate_kernel(events, sim.t_begin, sim.t_end)
    sharp = heldout.grey(sim.sharp)
    rows = []
    for level, frame in frames(scene, heldout.grey(sim.blurred)).items():
        for kernel_name, k in (("estimated", est.kernel), ("true", sim.kernel)):
            noise = jd.estimate_noise(frame, k)
            lam = _noise.loglinear(noise, REFERENCE)
            row = {"scene": scene.name, "level": level, "kernel": kernel_name, "noise": noise,
                   "attenuated": attenuated(np.asarray(k, np.float64), frame.shape),
                   "reference_lam": lam, "input_psnr": jd.psnr(sharp, frame),
                   "default_psnr": jd.psnr(sharp, np.asarray(jd.deconvolve(frame, k)))}
            row["psnr"] = [jd.psnr(sharp, np.asarray(jd.deconvolve(frame, k, method=jd.Cho(lam=m * lam))))
                           for m in multipliers]
            rows.append(row)
    return rows


def level_summary(rows: list[dict], level: str, multipliers: tuple[float, ...]) -> dict:
    """Per multiplier, the PSNR change against m = 1 over the level's rows (both kernels):
    mean, worst with either kernel, worst with the true kernel; and the default's change."""
    sel = [r for r in rows if r["level"] == level]
    ref = multipliers.index(1.0)
    d = np.array([[p - r["psnr"][ref] for p in r["psnr"]] for r in sel])
    true = np.array([r["kernel"] == "true" for r in sel])
    default = np.array([r["default_psnr"] - r["psnr"][ref] for r in sel])
    out = {"rows": len(sel), "noise_median": float(np.median([r["noise"] for r in sel])),
           "mean_db": d.mean(0).tolist(), "worst_db": d.min(0).tolist(),
           "worst_true_db": d[true].min(0).tolist(),
           "best_multiplier_median": float(np.median(np.array(multipliers)[d.argmax(1)])),
           "default_mean_db": float(default.mean()), "default_worst_db": float(default.min()),
           "below_input": {"reference": sum(r["psnr"][ref] < r["input_psnr"] for r in sel),
                           "default": sum(r["default_psnr"] < r["input_psnr"] for r in sel)}}
    for kernel in ("estimated", "true"):
        k = np.array([r["kernel"] == kernel for r in sel])
        out[f"default_mean_{kernel}_db"] = float(default[k].mean())
        out[f"default_worst_{kernel}_db"] = float(default[k].min())
    return out


def lead(rows: list[dict], multipliers: tuple[float, ...]) -> dict:
    """Per level, the frozen `LEAD` rule's PSNR change against m = 1 (interpolated): mean with
    each kernel, worst with either and with the true one."""
    out = {}
    grid, ref = np.log2(multipliers), multipliers.index(1.0)
    for level, (a, b) in LEAD.items():
        sel = [r for r in rows if r["level"] == level]
        q = [np.clip(a + b * r["attenuated"], grid[0], grid[-1]) for r in sel]
        d = np.array([np.interp(qi, grid, r["psnr"]) - r["psnr"][ref] for qi, r in zip(q, sel)])
        true = np.array([r["kernel"] == "true" for r in sel])
        out[level] = {"mean_estimated_db": float(d[~true].mean()), "mean_true_db": float(d[true].mean()),
                      "worst_db": float(d.min()), "worst_true_db": float(d[true].min())}
    return out


def choose(summ: dict) -> dict:
    """The rule: per level, the multiplier with the largest mean change among those within the
    level's tolerance (clean levels: worst true-kernel loss; noisy: worst loss, either kernel)."""
    out = {}
    for level in LEVELS[:-1]:  # the APS frames are a report: their noise is not a Gaussian level
        s = summ[level]
        worst = s["worst_true_db"] if level in CLEAN_LEVELS else s["worst_db"]
        tol = CLEAN_TOLERANCE if level in CLEAN_LEVELS else NOISY_TOLERANCE
        ok = [i for i, w in enumerate(worst) if w >= -tol]
        best = max(ok, key=lambda i: s["mean_db"][i])
        out[level] = {"multiplier": MULTIPLIERS[best], "noise": s["noise_median"],
                      "lam": MULTIPLIERS[best] * _noise.loglinear(s["noise_median"], REFERENCE)}
    return out


def markdown(suite: str, rows: list[dict], summ: dict, chosen: dict, leads: dict,
             multipliers: tuple[float, ...]) -> list[str]:
    ms = " | ".join(f"x{m:g}" for m in multipliers)
    lines = [
        f"# Cho's noise rule ({suite} suite)",
        "`lam = m * reference rule(estimated noise)`; PSNR change against m = 1, dB, mean over the "
        "scenes and both kernels (estimated and true), then the worst restoration with either kernel "
        "and with the true one. Default: `Cho()` as the package sets it at this commit. Below "
        "input: restorations below the frame's own PSNR (m = 1 / default).",
        "",
        f"| level | rows | median noise | {ms} | worst (either) | worst (true) | median best m | default: mean est / true, worst | below input |",
        "|---|---|---|" + "---|" * len(multipliers) + "---|---|---|---|---|",
    ]
    for level in LEVELS:
        s = summ[level]
        mean = " | ".join(f"{v:+.2f}" for v in s["mean_db"])
        worst = "/".join(f"{v:+.1f}" for v in s["worst_db"])
        worst_true = "/".join(f"{v:+.1f}" for v in s["worst_true_db"])
        lines.append(
            f"| {level} | {s['rows']} | {s['noise_median']:.4f} | {mean} | {worst} | {worst_true} | "
            f"{s['best_multiplier_median']:g} | {s['default_mean_estimated_db']:+.2f} / "
            f"{s['default_mean_true_db']:+.2f}, {s['default_worst_db']:+.2f} | "
            f"{s['below_input']['reference']} / {s['below_input']['default']} |")
    lines += ["", "The rule's choice per level (docs/calibration.md#noise-adaptive-regularisation):", "",
              "| level | median noise | m | lam |", "|---|---|---|---|"]
    lines += [f"| {lv} | {c['noise']:.4f} | {c['multiplier']:g} | {c['lam']:.3g} |" for lv, c in chosen.items()]
    if leads:
        lines += ["", "The kernel-shape lead (`LEAD`, fitted on the tuning run; interpolated PSNR change "
                  "against m = 1, dB):", "", "| level | mean, estimated | mean, true | worst | worst, true |",
                  "|---|---|---|---|---|"]
        lines += [f"| {lv} | {c['mean_estimated_db']:+.2f} | {c['mean_true_db']:+.2f} | {c['worst_db']:+.2f} | "
                  f"{c['worst_true_db']:+.2f} |" for lv, c in leads.items()]
    lines += ["", f"| scene | level | kernel | noise | attenuated | input dB | default dB | {ms} |",
              "|---|---|---|---|---|---|---|" + "---|" * len(multipliers)]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['level']} | {r['kernel']} | {r['noise']:.4f} | {r['attenuated']:.3f} | "
                     f"{r['input_psnr']:.2f} | "
                     f"{r['default_psnr']:.2f} | " + " | ".join(f"{p:.2f}" for p in r["psnr"]) + " |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", choices=sorted(suites.SUITES), default="tuning")
    ap.add_argument("--quick", action="store_true", help="three scenes of the suite")
    ap.add_argument("--reference-only", action="store_true",
                    help="only m = 1 and the default (the held-out check of a chosen table)")
    args = ap.parse_args()
    multipliers = (1.0,) if args.reference_only else MULTIPLIERS
    rec = _common.record()
    chosen_scenes = [s for s in suites.SUITES[args.suite] if not args.quick or s.name in QUICK[args.suite]]
    start = time.perf_counter()
    rows = []
    for scene in chosen_scenes:
        rows += run_scene(scene, multipliers)
        ref = multipliers.index(1.0)
        print(scene.name, " | ".join(f"{r['level']}/{r['kernel'][0]} {r['psnr'][ref]:.2f} best x"
                                     f"{multipliers[int(np.argmax(r['psnr']))]:g}" for r in rows[-2 * len(LEVELS):]),
              flush=True)
    summ = {level: level_summary(rows, level, multipliers) for level in LEVELS}
    chosen = {} if args.reference_only else choose(summ)
    leads = {} if args.reference_only else lead(rows, multipliers)
    stem = f"noise_lam_{args.suite}" + ("_quick" if args.quick else "") + ("_reference" if args.reference_only else "")
    paths = _common.write_results(stem, {"suite": args.suite, "multipliers": multipliers, "reference": REFERENCE,
                                         "summary": summ, "chosen": chosen, "lead": leads, "rows": rows},
                                  markdown(args.suite, rows, summ, chosen, leads, multipliers), rec, time.perf_counter() - start)
    print(chosen)
    print("wrote", *paths)


if __name__ == "__main__":
    main()
