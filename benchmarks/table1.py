"""Reproduce the paper's Table 1 on simulated 320x240 scenes (circle, wave, spiral).

Rows: the blurred input, EDI (Pan et al. 2019), scikit-image Richardson-Lucy with our kernel,
ours with Wiener, ours with Cho, and Cho with the true kernel ("oracle"). PSNR and SSIM against
the sharp mid-exposure frame, full frame, grey. The paper's published figures beside ours.

"With fusion" (the paper's last column): per case, a 5-frame sequence (`simulate_sequence`,
same image, pattern and blur; 40 ms exposures every 50 ms), every frame deblurred with its
estimated kernel (Cho), and the K = 2 neighbours on each side fused onto the middle frame with
`fusion.fuse_sequence` as `deblur --recording --fuse 2` calls it; the middle frame's PSNR/SSIM
with and without fusion, the gate's decisions and the time. One ringing case follows: the
neighbours restored with kernels 20 % too long, fused with the gate and with the paper's
ungated SIFT + RANSAC average (benchmarks/fusion.py has more of these).

    python benchmarks/table1.py            # 3 patterns x 3 source images
    python benchmarks/table1.py --quick    # one image per pattern

Writes benchmarks/results/table1.{json,md} (table1_quick.* with --quick) and
table1_examples.png.
"""

import argparse
import json
import pathlib
import sys
import time

import numpy as np
import skimage.restoration

from jaxdeblur import deconvolve, estimate_kernel, psnr, simulate, simulate_sequence, ssim
from jaxdeblur import fusion
from jaxdeblur._baselines.edi import edi
from jaxdeblur import KernelConfig

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import _common  # noqa: E402
from fusion import stretched  # noqa: E402  (benchmarks/fusion.py: a kernel-length error)

RESULTS = pathlib.Path(__file__).parent / "results"
PATTERNS = ("circle", "wave", "spiral")
IMAGES = ("camera", "astronaut", "brick")
# The paper's Table 1 (PSNR dB / SSIM): input, best other method, ours no fusion, ours.
PAPER = {
    "circle": ((15.85, 0.627), (18.49, 0.804), (20.85, 0.897), (20.01, 0.871)),
    "wave": ((15.42, 0.612), (15.61, 0.755), (23.02, 0.943), (22.35, 0.924)),
    "spiral": ((15.90, 0.614), (16.52, 0.699), (21.07, 0.890), (21.30, 0.893)),
}
N_FRAMES, FUSE_K = 5, 2
# The simulator's camera: band-limited, 0.5 px Gaussian optics (the physically right model, see
# jaxdeblur/_simulate.py; named here so the table does not move with the simulator's default).
CAMERA = dict(render="bandlimited", optical_blur=0.5)
RINGING_STRETCH = 1.2
ROWS = ("input", "edi", "rl_ours", "ours_wiener", "ours_cho", "oracle_cho")


def grey(img: np.ndarray) -> np.ndarray:
    return img if img.ndim == 2 else img.mean(axis=2)


def run_case(image: str, pattern: str, seed: int) -> tuple[dict, dict]:
    sim = simulate(image, pattern, blur_length=40.0, seed=seed, **CAMERA)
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


def run_fusion_case(image: str, pattern: str, seed: int, ringing: bool = False) -> dict:
    """The sequence's middle frame with and without fusion of its K = 2 neighbours a side."""
    seq = simulate_sequence(image, pattern, n_frames=N_FRAMES, blur_length=40.0, seed=seed, **CAMERA)
    config = KernelConfig()
    restored, kernels = [], []
    for f in seq.frames:
        est = estimate_kernel(seq.events, f.t_begin, f.t_end, config=config)
        kernels.append(est.kernel)
        restored.append(np.asarray(deconvolve(grey(f.blurred), est.kernel, method="cho")))
    mids = [f.t_mid for f in seq.frames]
    window = (seq.frames[0].t_end - seq.frames[0].t_begin) / config.n_windows  # as the pipeline
    mid = N_FRAMES // 2
    sharp = grey(seq.frames[mid].sharp)
    start = time.perf_counter()
    fused = fusion.fuse_sequence(restored, mids, seq.events, k=FUSE_K, config=config,
                                 window_duration=window)
    t_seq = time.perf_counter() - start
    res = fused[mid]
    shifts_true = [seq.shift(j, mid) for j in res.neighbour_frames]
    out = {
        "image": image, "pattern": pattern, "seed": seed, "events": len(seq.events),
        "unfused": [float(psnr(sharp, restored[mid])), float(ssim(sharp, restored[mid]))],
        "fused": [float(psnr(sharp, res.image)), float(ssim(sharp, res.image))],
        "neighbour_frames": list(res.neighbour_frames),
        "used_frames": [res.neighbour_frames[i] for i in res.used],
        "reasons": {int(res.neighbour_frames[r.index]): r.reason for r in res.neighbours},
        "prediction_error_px": {
            int(res.neighbour_frames[r.index]): float(np.hypot(*(np.asarray(r.predicted_shift) - t)))
            for r, t in zip(res.neighbours, shifts_true)
        },
        "fuse_middle_s": float(res.timings["total"]),
        "fuse_sequence_s": t_seq,
        "fuse_sequence_s_per_frame": t_seq / N_FRAMES,
    }
    if ringing:
        # The paper's failure case (Fig. 9): neighbours with severe ringing. The middle frame
        # keeps its own kernel; the neighbours are restored with kernels 20 % too long.
        bad = [restored[mid] if j == mid else np.asarray(deconvolve(
            grey(seq.frames[j].blurred), stretched(kernels[j], RINGING_STRETCH), method="cho"))
            for j in range(N_FRAMES)]
        ring = {}
        # The same event-predicted shifts as fuse_sequence passed above (not estimated again).
        js = list(res.neighbour_frames)
        shifts = [r.predicted_shift for r in res.neighbours]
        for mode, opts in {"gated": {}, "paper": {"gate": False, "refine": False,
                                                   "reference_weight": 1.0}}.items():
            r = fusion.fuse(bad[mid], [bad[j] for j in js], shifts, config=fusion.FusionConfig(**opts))
            ring[mode] = {"psnr": float(psnr(sharp, r.image)), "ssim": float(ssim(sharp, r.image)),
                          "used_frames": [js[i] for i in r.used],
                          "reasons": {int(js[q.index]): q.reason for q in r.neighbours}}
        ring["neighbour_psnr"] = [float(psnr(grey(seq.frames[j].sharp), bad[j])) for j in range(N_FRAMES) if j != mid]
        out["ringing"] = ring
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one source image per pattern")
    parser.add_argument("--no-fusion", action="store_true", help="skip the with-fusion column")
    parser.add_argument("--markdown-only", action="store_true",
                        help="rewrite the Markdown from the saved JSON (no runs)")
    args = parser.parse_args()
    _common.record_on_exit()  # the command, commit, tree, versions and load in every results file
    if args.markdown_only:
        stem = "table1_quick" if args.quick else "table1"
        d = json.loads((RESULTS / f"{stem}.json").read_text())
        images = list(dict.fromkeys(c["image"] for c in d["cases"]))
        write_markdown(d["summary"], d["cases"], d["fusion_cases"], d["command"], d["commit"], images,
                       stem, d["wall_s"], d.get("machine"))
        return
    images = IMAGES[:1] if args.quick else IMAGES
    cases, examples, fusion_cases = [], {}, []
    machine = _common.machine()  # before the run: its own load is not another job's
    t_start = time.perf_counter()
    for pattern in PATTERNS:
        for k, image in enumerate(images):
            case, outs = run_case(image, pattern, seed=k)
            cases.append(case)
            print(f"{pattern:7s} {image:10s} " + "  ".join(
                f"{r} {case['scores'][r][0]:.2f}" for r in ROWS)
                + f"  verr {100 * case['median_velocity_error']:.2f} %", flush=True)
            if k == 0:
                examples[pattern] = outs
            if not args.no_fusion:
                fc = run_fusion_case(image, pattern, seed=k, ringing=(pattern, k) == (PATTERNS[0], 0))
                fusion_cases.append(fc)
                print(f"{pattern:7s} {image:10s} fusion: unfused {fc['unfused'][0]:.2f} fused "
                      f"{fc['fused'][0]:.2f} used {fc['used_frames']} {fc['reasons']}", flush=True)
    summary = {}
    for pattern in PATTERNS:
        sel = [c for c in cases if c["pattern"] == pattern]
        summary[pattern] = {r: np.mean([c["scores"][r] for c in sel], axis=0).tolist() for r in ROWS}
        fsel = [c for c in fusion_cases if c["pattern"] == pattern]
        if fsel:
            summary[pattern]["sequence_unfused"] = np.mean([c["unfused"] for c in fsel], axis=0).tolist()
            summary[pattern]["sequence_fused"] = np.mean([c["fused"] for c in fsel], axis=0).tolist()
    commit = _common.commit()
    command = "python benchmarks/table1.py" + (" --quick" if args.quick else "") + (
        " --no-fusion" if args.no_fusion else "")
    stem = "table1_quick" if args.quick else "table1"
    RESULTS.mkdir(exist_ok=True)
    wall = time.perf_counter() - t_start
    (RESULTS / f"{stem}.json").write_text(json.dumps(
        {"command": command, "commit": commit, "machine": machine, "wall_s": wall, "cases": cases,
         "fusion_cases": fusion_cases, "summary": summary}, indent=2) + "\n")
    write_markdown(summary, cases, fusion_cases, command, commit, images, stem, wall, machine)
    if not args.quick:
        write_figure(examples)


def write_markdown(summary, cases, fusion_cases, command, commit, images, stem, wall, machine) -> None:
    names = {"input": "Input", "edi": "EDI (Pan 2019)", "rl_ours": "skimage RL + our kernel",
             "ours_wiener": "ours, Wiener", "ours_cho": "ours, Cho", "oracle_cho": "true kernel, Cho (oracle)"}
    lines = [
        "# Table 1 reproduction (simulated 320x240, blur path 40 px)", "",
        f"Command: `{command}` (commit {commit}; {wall / 60:.1f} min). "
        + (_common.load_sentence(machine) if machine else "Machine load not recorded.")
        + f" Source images: {', '.join(images)}; mean over them.",
        f"Simulator: `{CAMERA}` (band-limited camera: Gaussian optics, pixel-area integration, sampled",
        "exactly at sub-pixel positions), ESIM events, C = 0.2. PSNR dB / SSIM against the sharp",
        "mid-exposure frame, full frame, grey. Why brick lags: docs/results_notes.md (table1_estimator.md).", "",
        "| method | " + " | ".join(PATTERNS) + " |", "|---|" + "---|" * len(PATTERNS),
    ]
    for r in ROWS:
        lines.append(f"| {names[r]} | " + " | ".join(
            f"{summary[p][r][0]:.2f} / {summary[p][r][1]:.3f}" for p in PATTERNS) + " |")
    lines.append("| gain of ours (Cho) over input, dB | " + " | ".join(
        f"+{summary[p]['ours_cho'][0] - summary[p]['input'][0]:.2f}" for p in PATTERNS) + " |")
    lines.append("| ours (Cho) minus oracle, dB | " + " | ".join(
        f"{summary[p]['ours_cho'][0] - summary[p]['oracle_cho'][0]:+.2f}" for p in PATTERNS) + " |")
    if fusion_cases:
        lines.append(f"| ours (Cho), {N_FRAMES}-frame sequence, middle frame, no fusion | " + " | ".join(
            f"{summary[p]['sequence_unfused'][0]:.2f} / {summary[p]['sequence_unfused'][1]:.3f}" for p in PATTERNS) + " |")
        lines.append(f"| ours (Cho) + fusion (K = {FUSE_K}), middle frame | " + " | ".join(
            f"{summary[p]['sequence_fused'][0]:.2f} / {summary[p]['sequence_fused'][1]:.3f}" for p in PATTERNS) + " |")
        lines.append("| fusion gain, dB | " + " | ".join(
            f"{summary[p]['sequence_fused'][0] - summary[p]['sequence_unfused'][0]:+.2f}" for p in PATTERNS) + " |")
    lines += ["", "The paper's Table 1 (their source images, so compare gains, not absolute values):", "",
              "| | " + " | ".join(PATTERNS) + " |", "|---|" + "---|" * len(PATTERNS)]
    for i, label in enumerate(("Input", "best other method", "paper, no fusion", "paper, with fusion")):
        lines.append(f"| {label} | " + " | ".join(f"{PAPER[p][i][0]:.2f} / {PAPER[p][i][1]:.3f}" for p in PATTERNS) + " |")
    lines.append("| paper gain over input, dB | " + " | ".join(
        f"+{PAPER[p][2][0] - PAPER[p][0][0]:.2f}" for p in PATTERNS) + " |")
    lines.append("| paper fusion gain, dB | " + " | ".join(
        f"{PAPER[p][3][0] - PAPER[p][2][0]:+.2f}" for p in PATTERNS) + " |")
    lines += ["", "Per case (PSNR dB; median per-window velocity error):", "",
              "| pattern | image | events | " + " | ".join(ROWS) + " | velocity error |",
              "|---|---|---|" + "---|" * (len(ROWS) + 1)]
    for c in cases:
        lines.append(f"| {c['pattern']} | {c['image']} | {c['events']:,} | " + " | ".join(
            f"{c['scores'][r][0]:.2f}" for r in ROWS) + f" | {100 * c['median_velocity_error']:.2f} % |")
    if fusion_cases:
        lines += ["", f"With fusion, per case: middle frame of {N_FRAMES} (40 ms exposures every 50 ms), "
                  f"its K = {FUSE_K} neighbours a side fused by `fusion.fuse_sequence` (gate on, the "
                  "shipped defaults). PSNR dB / SSIM. `shift error`: event-predicted minus true "
                  "shift to the middle frame, px. `fuse`: the middle frame's `fuse` call; "
                  "`sequence`: the whole `fuse_sequence` call (inter-frame motion from the events "
                  "and all 5 frames fused) per frame.", "",
                  "| pattern | image | unfused | fused | gain dB | used | not used (why) | shift error px | fuse ms | sequence s / frame |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        worst = min(fusion_cases, key=lambda c: c["fused"][0] - c["unfused"][0])
        for c in fusion_cases:
            rejected = "; ".join(f"{j}: {why}" for j, why in c["reasons"].items() if why != "used") or "-"
            errs = ", ".join(f"{j}: {e:.2f}" for j, e in c["prediction_error_px"].items())
            lines.append(
                f"| {c['pattern']} | {c['image']} | {c['unfused'][0]:.2f} / {c['unfused'][1]:.3f} | "
                f"{c['fused'][0]:.2f} / {c['fused'][1]:.3f} | {c['fused'][0] - c['unfused'][0]:+.2f} | "
                f"{c['used_frames']} | {rejected} | {errs} | {1000 * c['fuse_middle_s']:.0f} | "
                f"{c['fuse_sequence_s_per_frame']:.2f} |")
        loss = worst["fused"][0] - worst["unfused"][0]
        lines += ["", f"Worst case: {worst['pattern']}/{worst['image']} {loss:+.2f} dB "
                  + ("(within the issue's bound: fusion never loses more than 0.2 dB)." if loss >= -0.2
                     else "(**beyond the issue's 0.2 dB bound**).")]
        for c in fusion_cases:
            if "ringing" in c:
                r = c["ringing"]
                lines += ["", f"Severe ringing (the paper's Fig. 9 failure), {c['pattern']}/{c['image']}: the "
                          f"neighbours restored with kernels {100 * (RINGING_STRETCH - 1):.0f} % too long "
                          f"(their PSNR {', '.join(f'{v:.1f}' for v in r['neighbour_psnr'])} dB), the middle "
                          "frame with its own estimate:", "",
                          "| fusion | PSNR / SSIM | used | why not |", "|---|---|---|---|",
                          f"| none | {c['unfused'][0]:.2f} / {c['unfused'][1]:.3f} | - | - |"]
                for mode, label in (("gated", "gated (shipped)"), ("paper", "paper: SIFT + RANSAC, no gate, plain average")):
                    why = "; ".join(f"{j}: {w}" for j, w in r[mode]["reasons"].items() if w != "used") or "-"
                    lines.append(f"| {label} | {r[mode]['psnr']:.2f} / {r[mode]['ssim']:.3f} | "
                                 f"{r[mode]['used_frames']} | {why} |")
                lines += ["", "benchmarks/results/fusion.md has more such cases (K = 1, 9 sequences, "
                          "naive and paper fusion beside the gate)."]
    (RESULTS / f"{stem}.md").write_text("\n".join(lines) + "\n")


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
