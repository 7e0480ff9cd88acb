"""Reproduce the paper's Table 1 on simulated 320x240 scenes (circle, wave, spiral).

Rows: the blurred input, EDI (Pan et al. 2019), scikit-image Richardson-Lucy with our kernel,
ours with Wiener, ours with Cho, and Cho with the true kernel ("oracle"). PSNR and SSIM against
the sharp mid-exposure frame, full frame, grey. The paper's published figures beside ours.

    python benchmarks/table1.py            # 3 patterns x 3 source images
    python benchmarks/table1.py --quick    # one image per pattern

Writes benchmarks/results/table1.{json,md} and table1_examples.png.
"""

import argparse
import json
import pathlib
import subprocess
import sys
import time

import numpy as np
import skimage.restoration

from jaxdeblur import deconvolve, estimate_kernel, psnr, simulate, ssim
from jaxdeblur._baselines.edi import edi

RESULTS = pathlib.Path(__file__).parent / "results"
PATTERNS = ("circle", "wave", "spiral")
IMAGES = ("camera", "astronaut", "brick")
# The paper's Table 1 (PSNR dB / SSIM): input, best other method, ours no fusion.
PAPER = {
    "circle": ((15.85, 0.627), (18.49, 0.804), (20.85, 0.897)),
    "wave": ((15.42, 0.612), (15.61, 0.755), (23.02, 0.943)),
    "spiral": ((15.90, 0.614), (16.52, 0.699), (21.07, 0.890)),
}
ROWS = ("input", "edi", "rl_ours", "ours_wiener", "ours_cho", "oracle_cho")


def grey(img: np.ndarray) -> np.ndarray:
    return img if img.ndim == 2 else img.mean(axis=2)


def run_case(image: str, pattern: str, seed: int) -> tuple[dict, dict]:
    sim = simulate(image, pattern, blur_length=40.0, seed=seed)
    blurred, sharp = grey(sim.blurred), grey(sim.sharp)
    t = {}
    start = time.perf_counter()
    est = estimate_kernel(sim.events, sim.t_begin, sim.t_end)
    t["kernel"] = time.perf_counter() - start
    outputs = {"input": blurred}
    start = time.perf_counter()
    outputs["edi"] = edi(sim.events, blurred, sim.t_begin, sim.t_end)[0]
    t["edi"] = time.perf_counter() - start
    outputs["rl_ours"] = skimage.restoration.richardson_lucy(blurred, est.kernel, num_iter=30)
    outputs["ours_wiener"] = np.asarray(deconvolve(blurred, est.kernel, method="wiener"))
    start = time.perf_counter()
    outputs["ours_cho"] = np.asarray(deconvolve(blurred, est.kernel, method="cho"))
    t["cho"] = time.perf_counter() - start
    outputs["oracle_cho"] = np.asarray(deconvolve(blurred, sim.kernel, method="cho"))
    scores = {row: (psnr(sharp, out), ssim(sharp, out)) for row, out in outputs.items()}
    vt = sim.velocity(est.window_times)
    err = np.linalg.norm(est.velocities - vt, axis=1) / np.linalg.norm(vt, axis=1)
    case = {
        "image": image, "pattern": pattern, "seed": seed, "events": len(sim.events),
        "scores": {k: [float(p), float(s)] for k, (p, s) in scores.items()},
        "median_velocity_error": float(np.median(err)), "timings_s": t,
    }
    return case, {"sharp": sharp, **outputs}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one source image per pattern")
    args = parser.parse_args()
    images = IMAGES[:1] if args.quick else IMAGES
    cases, examples = [], {}
    for pattern in PATTERNS:
        for k, image in enumerate(images):
            case, outs = run_case(image, pattern, seed=k)
            cases.append(case)
            print(f"{pattern:7s} {image:10s} " + "  ".join(
                f"{r} {case['scores'][r][0]:.2f}" for r in ROWS), flush=True)
            if k == 0:
                examples[pattern] = outs
    summary = {}
    for pattern in PATTERNS:
        sel = [c for c in cases if c["pattern"] == pattern]
        summary[pattern] = {r: np.mean([c["scores"][r] for c in sel], axis=0).tolist() for r in ROWS}
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    command = "python benchmarks/table1.py" + (" --quick" if args.quick else "")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "table1.json").write_text(json.dumps(
        {"command": command, "commit": commit, "cases": cases, "summary": summary}, indent=2) + "\n")
    write_markdown(summary, cases, command, commit, images)
    write_figure(examples)


def write_markdown(summary, cases, command, commit, images) -> None:
    names = {"input": "Input", "edi": "EDI (Pan 2019)", "rl_ours": "skimage RL + our kernel",
             "ours_wiener": "ours, Wiener", "ours_cho": "ours, Cho", "oracle_cho": "true kernel, Cho (oracle)"}
    lines = [
        "# Table 1 reproduction (simulated 320x240, blur path 40 px)", "",
        f"Command: `{command}` (commit {commit}). Source images: {', '.join(images)}; mean over them.",
        "PSNR dB / SSIM against the sharp mid-exposure frame, full frame, grey.", "",
        "| method | " + " | ".join(PATTERNS) + " |", "|---|" + "---|" * len(PATTERNS),
    ]
    for r in ROWS:
        lines.append(f"| {names[r]} | " + " | ".join(
            f"{summary[p][r][0]:.2f} / {summary[p][r][1]:.3f}" for p in PATTERNS) + " |")
    lines.append("| gain of ours (Cho) over input, dB | " + " | ".join(
        f"+{summary[p]['ours_cho'][0] - summary[p]['input'][0]:.2f}" for p in PATTERNS) + " |")
    lines.append("| ours (Cho) minus oracle, dB | " + " | ".join(
        f"{summary[p]['ours_cho'][0] - summary[p]['oracle_cho'][0]:+.2f}" for p in PATTERNS) + " |")
    lines += ["", "The paper's Table 1 (their source images, so compare gains, not absolute values):", "",
              "| | " + " | ".join(PATTERNS) + " |", "|---|" + "---|" * len(PATTERNS)]
    for i, label in enumerate(("Input", "best other method", "paper, no fusion")):
        lines.append(f"| {label} | " + " | ".join(f"{PAPER[p][i][0]:.2f} / {PAPER[p][i][1]:.3f}" for p in PATTERNS) + " |")
    lines.append("| paper gain over input, dB | " + " | ".join(
        f"+{PAPER[p][2][0] - PAPER[p][0][0]:.2f}" for p in PATTERNS) + " |")
    lines += ["", "Per case (PSNR dB; median per-window velocity error):", "",
              "| pattern | image | events | " + " | ".join(ROWS) + " | velocity error |",
              "|---|---|---|" + "---|" * (len(ROWS) + 1)]
    for c in cases:
        lines.append(f"| {c['pattern']} | {c['image']} | {c['events']:,} | " + " | ".join(
            f"{c['scores'][r][0]:.2f}" for r in ROWS) + f" | {100 * c['median_velocity_error']:.2f} % |")
    (RESULTS / "table1.md").write_text("\n".join(lines) + "\n")


def write_figure(examples) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = ("input", "edi", "ours_wiener", "ours_cho", "oracle_cho", "sharp")
    fig, axes = plt.subplots(len(examples), len(cols), figsize=(3 * len(cols), 2.4 * len(examples)),
                             layout="constrained", squeeze=False)
    for i, (pattern, outs) in enumerate(examples.items()):
        for j, col in enumerate(cols):
            ax = axes[i, j]
            ax.imshow(np.clip(outs[col], 0, 1), cmap="gray", vmin=0, vmax=1)
            ax.set_axis_off()
            label = col if col == "sharp" else f"{col} {psnr(outs['sharp'], outs[col]):.1f} dB"
            ax.set_title(f"{pattern}: {label}" if j == 0 else label, fontsize=8)
    fig.savefig(RESULTS / "table1_examples.png", dpi=80)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
