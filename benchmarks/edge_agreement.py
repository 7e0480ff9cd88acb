"""Does the no-reference edge-agreement score (`jaxdeblur.edge_agreement`) tell a restoration
that is worse than its input from one that is better? Tuning suite, known kernels made wrong.

    python benchmarks/edge_agreement.py            # the 27 tuning scenes
    python benchmarks/edge_agreement.py --quick    # 3 of them

Per scene (`benchmarks/suites.py`, `TUNING`) the blurred frame is deconvolved (Cho, defaults)
with the true kernel, with the true trajectory scaled in length by 0.7 to 1.3, with it bent by
1 and 2 px (a sinusoidal deviation), and with the estimator's own kernel (`KernelConfig()`);
clean, and with DAVIS-like frame noise (Gaussian sigma 0.01, then 8-bit quantisation). For each
restoration: its PSNR minus the input's (dB) and its score minus the input's, the score taken
as `deblur` takes it (events of mid-exposure +- `pipeline.EDGE_HALF_WINDOW` of the exposure).
Summary: how many restorations below the input's PSNR the score flags (score below the
input's), how many above it it flags wrongly, and the rank correlation of the two differences.

Writes `benchmarks/results/edge_agreement[_quick].json` and `.md`.
"""

import argparse
import pathlib
import sys
import time

import numpy as np
import scipy.stats

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402
import heldout  # noqa: E402
import suites  # noqa: E402

import jaxdeblur as jd  # noqa: E402
from jaxdeblur import pipeline  # noqa: E402
from jaxdeblur._kernel import rasterise_kernel  # noqa: E402

QUICK = ("camera/circle", "brick/spiral", "coffee/shake")
SCALES = (0.7, 0.8, 0.9, 1.1, 1.2, 1.3)
BENDS = (1.0, 2.0)  # px
NOISE = 0.01


def true_trajectory(sim, n: int = 2049) -> np.ndarray:
    """`[n, 2]` px: the simulated content's displacement relative to mid-exposure, uniform in time."""
    t = np.linspace(sim.t_begin, sim.t_end, n)
    return sim.displacement(t) - sim.displacement(np.array([0.5 * (sim.t_begin + sim.t_end)]))


def wrong_trajectories(sim) -> dict[str, np.ndarray]:
    """The true trajectory scaled in length by each of `SCALES` and bent by each of `BENDS`
    (a sinusoidal deviation): `[2049, 2]` px relative to mid-exposure, by name."""
    d = true_trajectory(sim)
    out = {f"length x{s:g}": d * s for s in SCALES}
    phase = np.linspace(0.0, 2.0 * np.pi, len(d))
    for a in BENDS:
        bent = d + a * np.stack([np.sin(phase), np.cos(2.0 * phase)], axis=1)
        out[f"bent {a:g} px"] = bent - bent[len(d) // 2]
    return out


def kernels(sim, estimated: np.ndarray) -> dict[str, np.ndarray]:
    out = {"true": sim.kernel, "estimated": estimated}
    out.update({name: rasterise_kernel(d) for name, d in wrong_trajectories(sim).items()})
    return out


def run_scene(scene: suites.Scene) -> list[dict]:
    sim, events = heldout.build(scene)
    est = jd.estimate_kernel(events, sim.t_begin, sim.t_end)
    sharp, clean = heldout.grey(sim.sharp), heldout.grey(sim.blurred)
    rng = np.random.default_rng(scene.seed)
    noisy = heldout.noisy_8bit(clean, NOISE, rng)
    mid, h = 0.5 * (sim.t_begin + sim.t_end), pipeline.EDGE_HALF_WINDOW * (sim.t_end - sim.t_begin)
    rows = []
    for frame_name, blurred in (("clean", clean), ("noisy", noisy)):
        s_in, p_in = jd.edge_agreement(blurred, events, mid, h), jd.psnr(sharp, blurred)
        for name, k in kernels(sim, est.kernel).items():
            out = np.clip(np.asarray(jd.deconvolve(blurred, k, method="cho")), 0, 1)
            rows.append({"scene": scene.name, "frame": frame_name, "kernel": name,
                         "psnr_gain_db": jd.psnr(sharp, out) - p_in,
                         "score_input": s_in, "score_output": jd.edge_agreement(out, events, mid, h)})
    return rows


def summary(rows: list[dict]) -> dict:
    gain = np.array([r["psnr_gain_db"] for r in rows])
    ds = np.array([r["score_output"] - r["score_input"] for r in rows])
    worse, better = gain < 0, gain >= 0
    return {"restorations": len(rows), "worse_than_input": int(worse.sum()),
            "worse_flagged": int((worse & (ds < 0)).sum()), "better": int(better.sum()),
            "better_flagged": int((better & (ds < 0)).sum()),
            "spearman": float(scipy.stats.spearmanr(gain, ds).statistic)}


def markdown(rows: list[dict], by_frame: dict) -> list[str]:
    lines = [
        "# Edge agreement against PSNR: restorations with known, wrong and estimated kernels (tuning suite)",
        "Flagged: the restoration's edge agreement below the input's (what `jaxdeblur deblur` warns "
        "about). Worse: its PSNR below the input's.",
        "",
        "| frames | restorations | worse than the input | of them flagged | better | of them flagged | rank correlation (PSNR gain, score gain) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, s in by_frame.items():
        lines.append(f"| {name} | {s['restorations']} | {s['worse_than_input']} | {s['worse_flagged']} | "
                     f"{s['better']} | {s['better_flagged']} | {s['spearman']:.2f} |")
    lines += ["", "| scene | frame | kernel | PSNR gain dB | score in | score out |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['frame']} | {r['kernel']} | {r['psnr_gain_db']:+.2f} | "
                     f"{r['score_input']:.3f} | {r['score_output']:.3f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help=f"only {', '.join(QUICK)}")
    args = ap.parse_args()
    rec = _common.record()
    chosen = [s for s in suites.TUNING if not args.quick or s.name in QUICK]
    start = time.perf_counter()
    rows = []
    for scene in chosen:
        rows += run_scene(scene)
        print(scene.name, " ".join(f"{r['kernel']}:{r['psnr_gain_db']:+.1f}/{r['score_output'] - r['score_input']:+.3f}"
                                   for r in rows[-len(SCALES) - len(BENDS) - 2:]), flush=True)
    by_frame = {name: summary([r for r in rows if r["frame"] == name]) for name in ("clean", "noisy")}
    print(by_frame)
    paths = _common.write_results("edge_agreement" + ("_quick" if args.quick else ""),
                                  {"summary": by_frame, "rows": rows}, markdown(rows, by_frame), rec,
                                  time.perf_counter() - start)
    print("wrote", *paths)


if __name__ == "__main__":
    main()
