"""Do no harm: Cho with draws of an uncertain kernel (its expected misfit), against plain Cho,
with the true, the estimated and deliberately wrong kernels.

    python benchmarks/do_no_harm.py --suite tuning      # choose the setting here
    python benchmarks/do_no_harm.py --suite held_out    # then report it here, once
    python benchmarks/do_no_harm.py --suite tuning --quick

Per scene (`benchmarks/suites.py`): the kernel is estimated (`KernelConfig()`) and its
split-half errors read off two splits of the sensor (`_uncertainty.estimate_uncertainty`). The
blurred frame is deconvolved (Cho, defaults) with the true kernel and the estimated one, clean
and with DAVIS-like noise (Gaussian sigma 0.01, then 8-bit quantisation), and, clean, with the
wrong kernels of `edge_agreement.py` (the true trajectory 0.7 to 1.3 times as long, or bent by
1 and 2 px). Each kernel is deconvolved as exact ("plain") and with the draws of each setting
of `SETTINGS` around its own trajectory: the split-half errors or none, and the length prior
`f`; and, as the oracle, with draws `d + z (d_true - d)` over `LENGTH_NODES` (the error's size
and direction known, its sign not). Gains are PSNR against the sharp frame minus the input's,
dB. Times (steady state): the kernel solve, the split-half solves, Cho plain and with draws.

Writes `benchmarks/results/do_no_harm_<suite>[_quick].json` and `.md`.
"""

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
from jaxdeblur._uncertainty import LENGTH_NODES, KernelUncertainty, estimate_uncertainty  # noqa: E402

NOISE = 0.01
QUICK = {"tuning": ("camera/circle", "brick/spiral", "coffee/shake"),
         "held_out": ("coins/line", "grass/shake", "page/wave")}


def setting(split: bool, f: float) -> str:
    return f"{'split-half' if split else 'no split'}, f={f:g}"


SETTINGS = [(True, 0.0), (False, 0.02), (False, 0.05), (False, 0.1), (False, 0.2), (True, 0.05)]


def second_moment(d: np.ndarray) -> np.ndarray:
    return d.T @ d / len(d)


def cho_with_draws(frame, unc: KernelUncertainty) -> np.ndarray:
    mean, draws = unc.kernels()
    return np.asarray(jd.deconvolve(frame, mean, kernel_samples=draws))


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
    split_errors = np.stack([np.stack([np.interp(grid, tr.times, e[:, i]) for i in range(2)], 1)
                             for e in unc.perturbations])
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
            if frame_name == "noisy" and group(name) == "wrong":
                continue
            d = trajectories[name]
            start = time.perf_counter()
            gains = {"plain": gain(np.asarray(jd.deconvolve(blurred, k)))}
            plain_s = time.perf_counter() - start
            none = np.zeros((1, *d.shape))
            for split, f in SETTINGS:
                # the split-half errors are the events', around whichever trajectory is deconvolved
                errors = split_errors if split else none
                start = time.perf_counter()
                gains[setting(split, f)] = gain(cho_with_draws(blurred, KernelUncertainty(d, errors, f)))
                draws_s = time.perf_counter() - start
            oracle = (LENGTH_NODES[:, None, None] * (truth - d)[None])
            gains["oracle"] = gain(cho_with_draws(blurred, KernelUncertainty(d, oracle, 0.0)))
            rows.append({"scene": scene.name, "frame": frame_name, "kernel": name, "gains_db": gains,
                         "error_rms_px": float(np.sqrt(np.trace(second_moment(d - truth)))),
                         "split_rms_px": float(np.sqrt(np.trace(unc.split_half))), "splits": list(unc.splits),
                         "kernel_s": kernel_s, "split_s": split_s, "cho_s": plain_s, "cho_draws_s": draws_s})
    return rows


def group(kernel: str) -> str:
    return kernel if kernel in ("true", "estimated") else "wrong"


CONDITIONS = (("clean", "true"), ("noisy", "true"), ("clean", "estimated"), ("noisy", "estimated"), ("clean", "wrong"))


def summary(rows: list[dict]) -> dict:
    out = {}
    for name in ["plain"] + [setting(*s) for s in SETTINGS] + ["oracle"]:
        entry = {}
        for frame, g in CONDITIONS:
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
    med = {k: float(np.median([r[k] for r in rows])) for k in ("kernel_s", "split_s", "cho_s", "cho_draws_s")}
    n = len({r["scene"] for r in rows})
    lines = [
        f"# Do no harm: Cho with draws of an uncertain kernel ({suite} suite, {n} scenes)",
        "",
        "Gain: PSNR against the sharp frame minus the input's, dB. Change: against plain Cho. "
        "Below: restorations below their input's PSNR. Wrong kernels (clean frames): the true trajectory "
        "x0.7 to x1.3 in length, bent by 1 and 2 px (8 per scene). `f`: the relative length prior; "
        "split-half: the events' errors; oracle: draws along the kernel's true error.",
        "",
        "| setting | clean, true: change mean / worst | noisy, true: change mean / worst | clean, estimated: gain mean / worst | noisy, estimated | clean, wrong: gain mean / worst, below | below the input, all |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, e in summ.items():
        ct, nt, ce, ne, cw = (e[f"{f}/{g}"] for f, g in CONDITIONS)
        lines.append(
            f"| {name} | {ct['mean_change']:+.2f} / {ct['worst_change']:+.2f} | {nt['mean_change']:+.2f} / {nt['worst_change']:+.2f} | "
            f"{ce['mean_gain']:+.2f} / {ce['worst_gain']:+.2f} | {ne['mean_gain']:+.2f} / {ne['worst_gain']:+.2f} | "
            f"{cw['mean_gain']:+.2f} / {cw['worst_gain']:+.2f}, {cw['below_input']} of {cw['n']} | {e['below_input']} |")
    names = [setting(*s) for s in SETTINGS]
    lines += ["", f"Steady state, median per scene: kernel solve {med['kernel_s']:.3f} s, the split-half solves "
                  f"{med['split_s']:.3f} s ({med['split_s'] / med['kernel_s']:.1f}x); Cho {med['cho_s']:.3f} s plain, "
                  f"{med['cho_draws_s']:.3f} s with draws (the last setting's).", "",
              "| scene | frame | kernel | error rms px | split-half rms px | plain | " + " | ".join(names) + " | oracle |",
              "|---|---|---|---|---|---|" + "---|" * len(names) + "---|"]
    for r in rows:
        g = r["gains_db"]
        lines.append(f"| {r['scene']} | {r['frame']} | {r['kernel']} | {r['error_rms_px']:.2f} | {r['split_rms_px']:.2f} | "
                     + " | ".join(f"{g[k]:+.2f}" for k in ["plain"] + names + ["oracle"]) + " |")
    return lines


def progress(rows: list[dict]) -> str:
    """One scene's line: per frame and kernel, plain Cho's gain over the input, then with the split-half draws."""
    return " ".join(f"{r['frame'][0]}/{r['kernel']}:{r['gains_db']['plain']:+.1f}>{r['gains_db'][setting(True, 0.0)]:+.1f}"
                    for r in rows)


def main() -> None:
    _common.run_suite_benchmark("do_no_harm", __doc__, QUICK, run_scene, summary, markdown, progress)


if __name__ == "__main__":
    main()
