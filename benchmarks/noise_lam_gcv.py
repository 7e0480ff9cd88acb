"""A per-frame lead for Cho's `lam`: generalised cross-validation (GCV) of a gradient-Tikhonov
deblur of the frame itself, evaluated on `noise_lam.py`'s restorations without re-running Cho.

    python benchmarks/noise_lam_gcv.py --fit tuning        # fit the map on tuning, report there
    python benchmarks/noise_lam_gcv.py --apply held_out    # the frozen map on another suite

`noise_lam.py --suite S` must have run (`benchmarks/results/noise_lam_S.json`): for every scene,
noise level and kernel (estimated, true) it holds Cho's PSNR at `lam = m * reference` for `m` in
0.5 to 8. This script rebuilds the same frames and kernels (seeded: the same arrays) and, for
each, finds the Tikhonov weight `t` minimising

    GCV(t) = sum |(1 - A) Y|^2 / (sum (1 - A))^2,   A = |K|^2 / (|K|^2 + t |D|^2),

on the frame's even (mirror) extension (`Y` its DFT, `K` the kernel's, `|D|^2` the forward
differences' power): a criterion of the frame and the kernel alone, which sees the noise level
and the kernel's attenuation together. The lead maps it to Cho's `lam` by
`log2 lam = a + b log2 t`.

The procedure, fixed before the tuning run: `a, b` by least squares of each tuning restoration's
best `lam` on the grid (both kernels, every level including APS) against its `log2 t`, then
frozen in `FIT` below; each restoration's PSNR at the rule's `lam` is interpolated in `log2 m`
between the grid's points (clipped to the grid, the clipped ones counted), and compared with
`m = 1` per level: mean with each kernel, worst with either and with the true one, and the
number below the input. The adoption bounds are `noise_lam.py`'s (clean levels: worst
true-kernel loss 0.1 dB; noisy levels: worst loss 0.3 dB); `--apply` reports, it does not fit.

Writes `benchmarks/results/noise_lam_gcv_<suite>.json` and `.md`.
"""

import argparse
import json
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402
import heldout  # noqa: E402
import noise_lam  # noqa: E402
import suites  # noqa: E402

import jaxdeblur as jd  # noqa: E402
from jaxdeblur._deconv import _fft, _linalg  # noqa: E402

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
WEIGHTS = np.logspace(-7, 0, 141)  # Tikhonov weights searched, 0.05 decades apart
# `log2 lam = a + b log2 t`, fitted by `--fit tuning` (d6985aa, R^2 0.71) and frozen here
# before any other suite.
FIT: tuple[float, float] | None = (-4.282, 0.575)


def gcv_weight(frame: np.ndarray, kernel: np.ndarray) -> float:
    """The Tikhonov weight `t` of `WEIGHTS` minimising GCV for `frame` `[h, w]` and `kernel`."""
    y = np.concatenate([frame, frame[::-1]], 0)
    y = np.concatenate([y, y[:, ::-1]], 1)  # even extension: no jump at the wrap
    shape = y.shape
    otf = np.asarray(_fft.psf_to_otf(kernel / kernel.sum(), shape), np.complex128)
    wy = 2 * np.pi * np.fft.fftfreq(shape[0])[:, None]
    wx = 2 * np.pi * np.fft.rfftfreq(shape[1])[None, :]
    d2 = (2 - 2 * np.cos(wy)) + (2 - 2 * np.cos(wx))
    power = np.abs(np.fft.rfft2(y)) ** 2
    k2 = np.abs(otf) ** 2
    count = np.asarray(_linalg.rfft_weights(shape), np.float64)  # the half plane's mirrored columns twice
    scores = []
    for t in WEIGHTS:
        keep = t * d2 / (k2 + t * d2 + 1e-30)  # 1 - A
        scores.append(np.sum(count * keep**2 * power) / np.sum(count * keep) ** 2)
    return float(WEIGHTS[int(np.argmin(scores))])


def rows_with_weights(suite: str) -> list[dict]:
    """`noise_lam`'s rows of `suite`, each with `gcv_weight` of its frame and kernel."""
    rows = json.loads((RESULTS / f"noise_lam_{suite}.json").read_text())["rows"]
    by_scene: dict[str, list[dict]] = {}
    for r in rows:
        by_scene.setdefault(r["scene"], []).append(r)
    for scene in suites.SUITES[suite]:
        if scene.name not in by_scene:
            continue
        sim, events = heldout.build(scene)
        est = jd.estimate_kernel(events, sim.t_begin, sim.t_end)
        kernels = {"estimated": np.asarray(est.kernel, np.float64), "true": np.asarray(sim.kernel, np.float64)}
        levels = noise_lam.frames(scene, heldout.grey(sim.blurred))
        for r in by_scene[scene.name]:
            frame, kernel = levels[r["level"]], kernels[r["kernel"]]
            # the same frame and kernel as noise_lam's run: the same noise estimate
            if not np.isclose(jd.estimate_noise(frame, kernel), r["noise"], rtol=1e-4, atol=1e-7):
                raise SystemExit(f"{scene.name} {r['level']} {r['kernel']}: not noise_lam's frame or kernel")
            r["gcv_weight"] = gcv_weight(np.asarray(frame, np.float64), kernel)
        print(scene.name, " ".join(f"{r['level']}/{r['kernel'][0]} {r['gcv_weight']:.2g}" for r in by_scene[scene.name]),
              flush=True)
    return [r for r in rows if "gcv_weight" in r]


def fit(rows: list[dict], multipliers) -> tuple[float, float, float]:
    """`(a, b, R^2)` of `log2 best lam = a + b log2 t` over `rows`."""
    x = np.log2([r["gcv_weight"] for r in rows])
    y = np.log2([multipliers[int(np.argmax(r["psnr"]))] * r["reference_lam"] for r in rows])
    b, a = np.polyfit(x, y, 1)
    residual = y - (a + b * x)
    return float(a), float(b), float(1 - residual.var() / y.var())


def evaluate(rows: list[dict], multipliers, a: float, b: float) -> dict:
    """Per level: the rule's interpolated PSNR change against m = 1 (mean per kernel, worst with
    either and with the true kernel), how many restorations fell below the input, and how many
    of the rule's `m` fell outside the grid (clipped)."""
    grid, ref = np.log2(multipliers), list(multipliers).index(1.0)
    out = {}
    for level in noise_lam.LEVELS:
        sel = [r for r in rows if r["level"] == level]
        q = np.array([a + b * np.log2(r["gcv_weight"]) - np.log2(r["reference_lam"]) for r in sel])
        clipped = int(np.sum((q < grid[0]) | (q > grid[-1])))
        q = np.clip(q, grid[0], grid[-1])
        psnr = np.array([np.interp(qi, grid, r["psnr"]) for qi, r in zip(q, sel)])
        d = psnr - np.array([r["psnr"][ref] for r in sel])
        true = np.array([r["kernel"] == "true" for r in sel])
        out[level] = {"rows": len(sel), "mean_estimated_db": float(d[~true].mean()),
                      "mean_true_db": float(d[true].mean()), "worst_db": float(d.min()),
                      "worst_true_db": float(d[true].min()), "median_multiplier": float(2 ** np.median(q)),
                      "clipped": clipped,
                      "below_input": int(sum(p < r["input_psnr"] for p, r in zip(psnr, sel))),
                      "below_input_reference": int(sum(r["psnr"][ref] < r["input_psnr"] for r in sel))}
    return out


def within_bounds(summary: dict) -> dict[str, bool]:
    """`noise_lam`'s adoption bounds per level (APS: a report, as there)."""
    out = {}
    for level, s in summary.items():
        if level == "aps":
            continue
        if level in noise_lam.CLEAN_LEVELS:
            out[level] = s["worst_true_db"] >= -noise_lam.CLEAN_TOLERANCE
        else:
            out[level] = s["worst_db"] >= -noise_lam.NOISY_TOLERANCE
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--fit", choices=sorted(suites.SUITES), help="fit the map on this suite and report there")
    mode.add_argument("--apply", choices=sorted(suites.SUITES), help="report the frozen FIT on this suite")
    args = ap.parse_args()
    suite = args.fit or args.apply
    rec = _common.record()
    start = time.perf_counter()
    multipliers = json.loads((RESULTS / f"noise_lam_{suite}.json").read_text())["multipliers"]
    rows = rows_with_weights(suite)
    if args.fit:
        a, b, r2 = fit(rows, multipliers)
    else:
        if FIT is None:
            raise SystemExit("FIT is not frozen yet: run --fit tuning and copy its (a, b) into FIT")
        (a, b), r2 = FIT, None
    summary = evaluate(rows, multipliers, a, b)
    bounds = within_bounds(summary)
    data = {"suite": suite, "mode": "fit" if args.fit else "apply", "a": a, "b": b, "r2": r2,
            "summary": summary, "within_bounds": bounds,
            "rows": [{k: r[k] for k in ("scene", "level", "kernel", "noise", "reference_lam", "gcv_weight")}
                     for r in rows]}
    md = [f"# Cho's `lam` from GCV of the frame ({suite} suite, {data['mode']})", "",
          f"`log2 lam = {a:.3f} + {b:.3f} log2 t`" + (f" (fitted here, R^2 {r2:.2f})" if r2 is not None else
                                                     " (frozen from the tuning fit)")
          + "; PSNR change against the reference rule (m = 1), interpolated on noise_lam's grid, dB.", "",
          "| level | rows | median m | clipped | mean, estimated | mean, true | worst | worst, true | "
          "below input (rule / m = 1) | within the bounds |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for level, s in summary.items():
        ok = bounds.get(level)
        md.append(f"| {level} | {s['rows']} | {s['median_multiplier']:.2f} | {s['clipped']} | "
                  f"{s['mean_estimated_db']:+.2f} | {s['mean_true_db']:+.2f} | {s['worst_db']:+.2f} | "
                  f"{s['worst_true_db']:+.2f} | {s['below_input']} / {s['below_input_reference']} | "
                  f"{'report' if ok is None else ('yes' if ok else 'no')} |")
    paths = _common.write_results(f"noise_lam_gcv_{suite}", data, md, rec, time.perf_counter() - start)
    print("\n".join(md))
    print("wrote", *paths)


if __name__ == "__main__":
    main()
