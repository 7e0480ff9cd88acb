"""Sensitivity of the restored PSNR to the number of windows N, the window length T (fraction
of D) and the event rate (uniform seeded subsampling of the events).

    python benchmarks/sensitivity.py           # 3 scenes
    python benchmarks/sensitivity.py --quick   # 1 scene, fewer points

N and T set array shapes (how many windows, which events fall in each), so each value is its
own compiled program and the sweep over them is a loop; the event-rate sweep reuses one program
per bucket. Writes benchmarks/results/sensitivity.{json,md,png}.
"""

import argparse
import json
import sys
import pathlib
import subprocess
import time

import numpy as np

from jaxdeblur import Events, KernelConfig, deconvolve, estimate_kernel, psnr, simulate

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402  (benchmarks/: the record every results file carries)

RESULTS = pathlib.Path(__file__).parent / "results"
SCENES = (("camera", "spiral"), ("brick", "circle"), ("astronaut", "wave"))


def grey(img):
    return img if img.ndim == 2 else img.mean(axis=2)


def subsample(events: Events, fraction: float, seed: int) -> Events:
    keep = np.random.default_rng(seed).random(len(events)) < fraction
    return Events(events.x[keep], events.y[keep], events.t[keep], events.p[keep], events.sensor_size)


def score(sim, events, config) -> tuple[float, float]:
    est = estimate_kernel(events, sim.t_begin, sim.t_end, config=config)
    out = np.asarray(deconvolve(grey(sim.blurred), est.kernel, method="wiener"))
    vt = sim.velocity(est.window_times)
    err = np.median(np.linalg.norm(est.velocities - vt, axis=1) / np.linalg.norm(vt, axis=1))
    return psnr(grey(sim.sharp), out), float(err)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    _common.record_on_exit()  # the command, commit, tree, versions and load in every results file
    scenes = SCENES[:1] if args.quick else SCENES
    n_values = (2, 4, 8, 16) if args.quick else (2, 3, 4, 6, 8, 12, 16, 24)
    t_values = (0.5, 1.0, 2.0) if args.quick else (0.5, 0.75, 1.0, 1.5, 2.0)
    rates = (1.0, 0.3, 0.1) if args.quick else (1.0, 0.5, 0.2, 0.1, 0.05, 0.02)
    rows = []
    start = time.perf_counter()
    for image, pattern in scenes:
        sim = simulate(image, pattern, blur_length=40.0, seed=0)
        oracle = psnr(grey(sim.sharp), np.asarray(deconvolve(grey(sim.blurred), sim.kernel, method="wiener")))
        base = dict(scene=f"{image}/{pattern}", events=len(sim.events), oracle_wiener=oracle)
        for n in n_values:
            p, e = score(sim, sim.events, KernelConfig(n_windows=n))
            rows.append(base | dict(sweep="N", value=n, psnr=p, velocity_error=e))
        for t in t_values:
            p, e = score(sim, sim.events, KernelConfig(window_length=t))
            rows.append(base | dict(sweep="T", value=t, psnr=p, velocity_error=e))
        for r in rates:
            p, e = score(sim, subsample(sim.events, r, seed=1), KernelConfig())
            rows.append(base | dict(sweep="rate", value=r, psnr=p, velocity_error=e))
        print(f"{image}/{pattern} done ({time.perf_counter() - start:.0f} s)", flush=True)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    command = "python benchmarks/sensitivity.py" + (" --quick" if args.quick else "")
    RESULTS.mkdir(exist_ok=True)
    stem = "sensitivity_quick" if args.quick else "sensitivity"  # a quick run keeps the full results
    (RESULTS / f"{stem}.json").write_text(json.dumps({"command": command, "commit": commit, "rows": rows}, indent=2) + "\n")
    lines = [f"# Sensitivity to N, T and the event rate", "",
             f"Command: `{command}` (commit {commit}). Wiener deconvolution (fast; the kernel is what varies),",
             "PSNR dB of the restored frame against the sharp one; velocity error is the median per-window",
             "relative error. Defaults elsewhere (the N and rate rows): N = 8, T = 1.25 D, all events.", ""]
    for sweep, label in (("N", "windows N"), ("T", "window length T / D"), ("rate", "fraction of events kept")):
        sel = [r for r in rows if r["sweep"] == sweep]
        values = sorted({r["value"] for r in sel})
        lines += [f"## {label}", "", "| scene | oracle | " + " | ".join(f"{v:g}" for v in values) + " |",
                  "|---|---|" + "---|" * len(values)]
        for s in dict.fromkeys(r["scene"] for r in sel):
            cells = {r["value"]: r for r in sel if r["scene"] == s}
            oracle = cells[values[0]]["oracle_wiener"]
            lines.append(f"| {s} | {oracle:.2f} | " + " | ".join(
                f"{cells[v]['psnr']:.2f} ({100 * cells[v]['velocity_error']:.1f} %)" for v in values) + " |")
        lines.append("")
    (RESULTS / f"{stem}.md").write_text("\n".join(lines) + "\n")
    plot(rows, stem)


def plot(rows, stem: str = "sensitivity") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), layout="constrained")
    for ax, (sweep, label, log) in zip(axes, (("N", "windows N", True), ("T", "T / D", False),
                                               ("rate", "fraction of events kept", True))):
        sel = [r for r in rows if r["sweep"] == sweep]
        for s in dict.fromkeys(r["scene"] for r in sel):
            pts = sorted((r["value"], r["psnr"] - r["oracle_wiener"]) for r in sel if r["scene"] == s)
            ax.plot(*zip(*pts), "o-", label=s)
        ax.set_xlabel(label)
        if log:
            ax.set_xscale("log")
        ax.set_ylabel("PSNR minus true-kernel PSNR (dB)")
        ax.axhline(0, color="grey", lw=0.5)
        ax.legend(fontsize=7)
    fig.savefig(RESULTS / f"{stem}.png", dpi=80)
    plt.close(fig)


if __name__ == "__main__":
    main()
