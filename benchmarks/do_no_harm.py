"""Do no harm: restorations weighed by the kernel's uncertainty (`trust_blend`), against plain
Cho, with the true, the estimated and deliberately wrong kernels.

    python benchmarks/do_no_harm.py --suite tuning      # choose the setting here
    python benchmarks/do_no_harm.py --suite held_out    # then report it here, once
    python benchmarks/do_no_harm.py --suite tuning --quick

Per scene (`benchmarks/suites.py`): the kernel is estimated (`KernelConfig()`) and its
split-half covariance taken (`_trust.estimate_uncertainty`, the two sensor splits). The blurred
frame, clean and with DAVIS-like noise (Gaussian sigma 0.01, then 8-bit quantisation), is
deconvolved (Cho, defaults) with the true kernel, the estimated one and the wrong ones of
`edge_agreement.py` (the true trajectory 0.7 to 1.3 times as long, or bent by 1 and 2 px).
Each restoration is then kept as it is ("plain") and blended by `trust_blend` with the
covariance `split-half (or none) + length_covariance(its own trajectory, f)` for each `f` of
`FRACTIONS`; and, as the oracle, with the covariance of its trajectory's true error. Gains are
PSNR against the sharp frame minus the input's, dB. Times: the kernel solve and the split-half
solves (steady state, same compiled program), the blend.

Writes `benchmarks/results/do_no_harm_<suite>[_quick].json` and `.md`.
"""

import argparse
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402
import edge_agreement  # noqa: E402
import heldout  # noqa: E402
import suites  # noqa: E402

import jaxdeblur as jd  # noqa: E402
from jaxdeblur._kernel import rasterise_kernel  # noqa: E402
from jaxdeblur._trust import estimate_uncertainty, length_covariance, trust_blend  # noqa: E402

FRACTIONS = (0.0, 0.025, 0.05, 0.075, 0.1, 0.2)
NOISE = 0.01
QUICK = {"tuning": ("camera/circle", "brick/spiral", "coffee/shake"),
         "held_out": ("coins/line", "grass/shake", "page/wave")}


def setting(split: bool, f: float) -> str:
    return f"{'split-half' if split else 'no split'}, f={f:g}"


SETTINGS = [(split, f) for split in (False, True) for f in FRACTIONS if split or f > 0]


def second_moment(d: np.ndarray) -> np.ndarray:
    return d.T @ d / len(d)


def run_scene(scene: suites.Scene) -> list[dict]:
    sim, events = heldout.build(scene)
    t0, t1 = sim.t_begin, sim.t_end
    jd.estimate_kernel(events, t0, t1)  # compile
    start = time.perf_counter()
    est = jd.estimate_kernel(events, t0, t1)
    kernel_s = time.perf_counter() - start
    start = time.perf_counter()
    unc = estimate_uncertainty(events, t0, t1, est, config=jd.KernelConfig(), split_half=True, length_fraction=0.0)
    split_s = time.perf_counter() - start
    truth = edge_agreement.true_trajectory(sim)
    grid = np.linspace(t0, t1, len(truth))
    tr = est.trajectory
    est_d = np.stack([np.interp(grid, tr.times, tr.displacements[:, i]) for i in range(2)], 1)
    trajectories = {"true": truth, "estimated": est_d, **edge_agreement.wrong_trajectories(sim)}
    kernels = {"true": sim.kernel, "estimated": est.kernel}
    kernels.update({k: rasterise_kernel(d) for k, d in trajectories.items() if k not in kernels})
    sharp, clean = heldout.grey(sim.sharp), heldout.grey(sim.blurred)
    noisy = heldout.noisy_8bit(clean, NOISE, np.random.default_rng(scene.seed))
    rows = []
    for frame_name, blurred in (("clean", clean), ("noisy", noisy)):
        p_in = jd.psnr(sharp, blurred)

        def gain(image):
            return jd.psnr(sharp, np.clip(image, 0.0, 1.0)) - p_in

        for name, k in kernels.items():
            x = np.clip(np.asarray(jd.deconvolve(blurred, k, method="cho")), 0.0, 1.0)
            d = trajectories[name]
            gains = {"plain": gain(x)}
            for split, f in SETTINGS:
                cov = (unc.split_half if split else 0.0) + length_covariance(d, f)
                gains[setting(split, f)] = gain(trust_blend(blurred, x, cov))
            error = second_moment(d - truth)
            start = time.perf_counter()
            gains["oracle"] = gain(trust_blend(blurred, x, error))
            blend_s = time.perf_counter() - start
            rows.append({"scene": scene.name, "frame": frame_name, "kernel": name, "gains_db": gains,
                         "error_rms_px": float(np.sqrt(np.trace(error))), "split_rms_px": float(np.sqrt(np.trace(unc.split_half))),
                         "splits": list(unc.splits), "kernel_s": kernel_s, "split_s": split_s, "blend_s": blend_s})
    return rows


def group(kernel: str) -> str:
    return kernel if kernel in ("true", "estimated") else "wrong"


def summary(rows: list[dict]) -> dict:
    out = {}
    for name in ["plain"] + [setting(*s) for s in SETTINGS] + ["oracle"]:
        entry = {}
        for frame in ("clean", "noisy"):
            for g in ("true", "estimated", "wrong"):
                sel = [r for r in rows if r["frame"] == frame and group(r["kernel"]) == g]
                gains = np.array([r["gains_db"][name] for r in sel])
                change = gains - np.array([r["gains_db"]["plain"] for r in sel])
                entry[f"{frame}/{g}"] = {"mean_gain": float(gains.mean()), "worst_gain": float(gains.min()),
                                         "below_input": int((gains < 0).sum()), "n": len(sel),
                                         "mean_change": float(change.mean()), "worst_change": float(change.min())}
        entry["below_input"] = sum(v["below_input"] for v in entry.values())
        out[name] = entry
    return out


def markdown(suite: str, rows: list[dict], summ: dict) -> list[str]:
    kernel_s = np.median([r["kernel_s"] for r in rows])
    split_s = np.median([r["split_s"] for r in rows])
    blend_s = np.median([r["blend_s"] for r in rows])
    n = len({r["scene"] for r in rows})
    lines = [
        f"# Do no harm: restorations weighed by the kernel's uncertainty ({suite} suite, {n} scenes)",
        "",
        "Gain: PSNR against the sharp frame minus the input's, dB. Change: against plain Cho. "
        "Below: restorations below their input's PSNR. Wrong kernels: the true trajectory x0.7 to x1.3 "
        "in length, bent by 1 and 2 px (8 per frame). `f`: the relative length prior; oracle: the "
        "covariance of the kernel's true error.",
        "",
        "| setting | clean, true: change mean / worst | clean, estimated: gain mean / worst | noisy, estimated | clean, wrong: gain mean / worst, below | noisy, wrong | below the input, all |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, e in summ.items():
        ct, ce, ne, cw, nw = (e[k] for k in ("clean/true", "clean/estimated", "noisy/estimated", "clean/wrong", "noisy/wrong"))
        lines.append(
            f"| {name} | {ct['mean_change']:+.2f} / {ct['worst_change']:+.2f} | {ce['mean_gain']:+.2f} / {ce['worst_gain']:+.2f} | "
            f"{ne['mean_gain']:+.2f} / {ne['worst_gain']:+.2f} | {cw['mean_gain']:+.2f} / {cw['worst_gain']:+.2f}, {cw['below_input']} of {cw['n']} | "
            f"{nw['mean_gain']:+.2f} / {nw['worst_gain']:+.2f}, {nw['below_input']} of {nw['n']} | {e['below_input']} |")
    lines += ["", f"Steady state, median per scene: kernel solve {kernel_s:.3f} s, the split-half solves "
                  f"{split_s:.3f} s ({split_s / kernel_s:.1f}x), the blend {1e3 * blend_s:.1f} ms.", "",
              "| scene | frame | kernel | error rms px | split-half rms px | plain | " + " | ".join(setting(*s) for s in SETTINGS) + " | oracle |",
              "|---|---|---|---|---|---|" + "---|" * len(SETTINGS) + "---|"]
    for r in rows:
        g = r["gains_db"]
        lines.append(f"| {r['scene']} | {r['frame']} | {r['kernel']} | {r['error_rms_px']:.2f} | {r['split_rms_px']:.2f} | "
                     + " | ".join(f"{g[k]:+.2f}" for k in ["plain"] + [setting(*s) for s in SETTINGS] + ["oracle"]) + " |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", choices=sorted(suites.SUITES), default="tuning")
    ap.add_argument("--quick", action="store_true", help="three scenes of the suite")
    args = ap.parse_args()
    rec = _common.record()
    chosen = [s for s in suites.SUITES[args.suite] if not args.quick or s.name in QUICK[args.suite]]
    start = time.perf_counter()
    rows = []
    for scene in chosen:
        part = run_scene(scene)
        rows += part
        print(scene.name, " ".join(f"{r['frame'][0]}/{r['kernel']}:{r['gains_db']['plain']:+.1f}>{r['gains_db'][setting(True, 0.0)]:+.1f}"
                                   for r in part), flush=True)
    summ = summary(rows)
    stem = f"do_no_harm_{args.suite}" + ("_quick" if args.quick else "")
    paths = _common.write_results(stem, {"summary": summ, "rows": rows}, markdown(args.suite, rows, summ), rec,
                                  time.perf_counter() - start)
    print("\n".join(markdown(args.suite, rows, summ)[:len(summ) + 8]))
    print("wrote", *paths)


if __name__ == "__main__":
    main()
