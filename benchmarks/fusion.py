"""Frame fusion: PSNR unfused vs fused per simulated sequence, the gate's decisions, timings.

    /work/venv/bin/python benchmarks/fusion.py [--size 320 240] [--frames 5] [--quick]
    /work/venv/bin/python benchmarks/fusion.py --shifts   (inter-frame shift accuracy only)

For every case (pattern x source image) a sequence of `--frames` exposures (40 ms every 50 ms,
40 px of blur per exposure) is simulated; every frame is restored twice, with the kernel
estimated from its events (`estimate_kernel`, the pipeline's path) and with the true kernel
("oracle"); the inter-frame shifts come from the events (`fusion.sequence_shifts`, checked
against the simulator's truth); every frame is fused with its K = 1 neighbours on each side by

- `gated`: `fuse(...)` as shipped (SIFT around the event prediction, RANSAC, ECC refinement,
  quality gate, reference weighted 2 in the average);
- `naive`: the same alignment with the gate off and the plain average (every neighbour with
  a homography is used);
- `paper`: the paper's alignment (SIFT + RANSAC, no refinement), no gate, plain average.

Two ringing cases follow: the neighbours of every frame restored with kernels 20 % too long
(the reference with its estimated kernel), and every frame restored with kernels 15 % too
long. Accuracy is checked before timing (PSNR against the simulator's sharp mid-exposure
frame). Results: benchmarks/results/fusion.{json,md}.

`--shifts` measures the inter-frame shift alone (`fusion.interframe_motion`) against the
simulator's truth, before (the previous method: one `estimate_kernel` over the two
mid-exposures, no padding, no span refinement) and after, on the sequences the refinement's
settings were chosen on ("tuned") and on others ("held out": other images, seed 2), at
160x120 / 20 px and 320x240 / 40 px of blur per exposure. Results:
benchmarks/results/fusion_shifts.{json,md}.
"""

import argparse
import dataclasses
import json
import math
import pathlib
import platform
import subprocess
import sys
import time

import numpy as np
import scipy.ndimage as ndi

import jaxdeblur
from jaxdeblur import fusion
from jaxdeblur._deconv import deconvolve
from jaxdeblur._estimate import KernelConfig, estimate_kernel
from jaxdeblur._metrics import psnr, ssim

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
PATTERNS = ("circle", "wave", "spiral")
IMAGES = ("camera", "brick", "coffee")
MODES = {
    "gated": {},
    "naive": {"gate": False, "reference_weight": 1.0},
    "paper": {"gate": False, "refine": False, "reference_weight": 1.0},
}


def stretched(kernel: np.ndarray, s: float) -> np.ndarray:
    """The kernel's path scaled by `s` about its centre (a kernel-length error)."""
    r = kernel.shape[0] // 2
    R = int(np.ceil(r * max(s, 1.0)))
    yy, xx = np.mgrid[-R : R + 1, -R : R + 1].astype(np.float64)
    out = np.maximum(ndi.map_coordinates(kernel.astype(np.float64), [yy / s + r, xx / s + r], order=1), 0)
    return (out / out.sum()).astype(np.float32)


def fuse_all(images, neighbours_of, shifts_of, sharp, *, modes=MODES):
    """Fuse every frame; per mode, per frame: PSNR, SSIM, used neighbours, reasons, time."""
    out = {}
    n = len(images)
    for mode, opts in modes.items():
        frames = []
        for i in range(n):
            js = [j for j in (i - 1, i + 1) if 0 <= j < n]
            nbs = [neighbours_of(j) for j in js]
            res = fusion.fuse(images[i], nbs, [shifts_of(j, i) for j in js], **opts)
            frames.append({
                "frame": i,
                "neighbour_frames": js,
                "used_frames": [js[u] for u in res.used],
                "reasons": [r.reason for r in res.neighbours],
                "psnr": psnr(res.image, sharp[i]),
                "ssim": ssim(res.image, sharp[i]),
                "fuse_s": res.timings["total"],
            })
        out[mode] = frames
    return out


def run_case(pattern, image, size, n_frames, seed=0):
    t0 = time.perf_counter()
    q = jaxdeblur.simulate_sequence(image, pattern, n_frames=n_frames, sensor_size=size,
                                    blur_length=40.0, seed=seed)
    t_sim = time.perf_counter() - t0
    sharp = [f.sharp for f in q.frames]
    mids = [f.t_mid for f in q.frames]
    est_time, kernels = [], []
    for f in q.frames:
        t0 = time.perf_counter()
        kernels.append(estimate_kernel(q.events, f.t_begin, f.t_end).kernel)
        est_time.append(time.perf_counter() - t0)
    restored = {
        "estimated": [np.asarray(deconvolve(f.blurred, k)) for f, k in zip(q.frames, kernels)],
        "oracle": [np.asarray(deconvolve(f.blurred, f.kernel)) for f in q.frames],
    }
    steps = fusion.sequence_shifts(q.events, mids)
    shift_err = [float(np.hypot(*(np.asarray(s.shift) - q.shift(m, m + 1)))) for m, s in enumerate(steps)]

    def shifts_of(j, i):
        return fusion.neighbour_shift(steps, j, i)

    case = {
        "pattern": pattern, "image": image, "n_events": len(q.events), "simulate_s": t_sim,
        "kernel_estimate_s": est_time,
        "interframe_shift_error_px": shift_err,
        "interframe_solve_s": [s.timings["solve"] for s in steps],
        "blurred_psnr": [psnr(f.blurred, f.sharp) for f in q.frames],
        "restorations": {},
    }
    for name, imgs in restored.items():
        res = fuse_all(imgs, lambda j, imgs=imgs: imgs[j], shifts_of, sharp)
        res["unfused"] = [{"frame": i, "psnr": psnr(im, sharp[i]), "ssim": ssim(im, sharp[i])}
                          for i, im in enumerate(imgs)]
        case["restorations"][name] = res
    return case, q, restored, kernels, shifts_of


def ringing_cases(q, restored, kernels, shifts_of):
    """Severe ringing: (a) every frame's neighbours restored with kernels 20 % too long,
    (b) every frame restored with kernels 15 % too long (fused onto each other)."""
    sharp = [f.sharp for f in q.frames]
    est = restored["estimated"]
    long20 = [np.asarray(deconvolve(f.blurred, stretched(k, 1.2))) for f, k in zip(q.frames, kernels)]
    long15 = [np.asarray(deconvolve(f.blurred, stretched(k, 1.15))) for f, k in zip(q.frames, kernels)]
    out = {}
    a = fuse_all(est, lambda j: long20[j], shifts_of, sharp)
    a["unfused"] = [{"frame": i, "psnr": psnr(im, sharp[i]), "ssim": ssim(im, sharp[i])} for i, im in enumerate(est)]
    a["neighbour_psnr"] = [psnr(im, sharp[i]) for i, im in enumerate(long20)]
    out["neighbours ringing (kernels +20 %)"] = a
    b = fuse_all(long15, lambda j: long15[j], shifts_of, sharp)
    b["unfused"] = [{"frame": i, "psnr": psnr(im, sharp[i]), "ssim": ssim(im, sharp[i])} for i, im in enumerate(long15)]
    out["every frame ringing (kernels +15 %)"] = b
    return out


def summary_row(label, res):
    un = np.array([f["psnr"] for f in res["unfused"]])
    row = {"case": label, "unfused_psnr": float(un.mean())}
    for mode in MODES:
        p = np.array([f["psnr"] for f in res[mode]])
        row[f"{mode}_psnr"] = float(p.mean())
        row[f"{mode}_min_gain"] = float((p - un).min())
    row["used"] = [f["used_frames"] for f in res["gated"]]
    row["fuse_ms_median"] = 1e3 * float(np.median([f["fuse_s"] for f in res["gated"]]))
    return row


TUNED = (("camera", "wave"), ("brick", "circle"), ("astronaut", "spiral"), ("grass", "line"),
         ("coffee", "wave"), ("gravel", "spiral"), ("chelsea", "circle"), ("text", "line"))
HELD_OUT = (("rocket", "circle"), ("moon", "wave"), ("page", "spiral"), ("cat", "line"),
            ("immunohistochemistry", "circle"), ("retina", "spiral"), ("colorwheel", "wave"),
            ("logo", "line"))


def previous_shift(events, t_a, t_b, window_duration=fusion.DEFAULT_WINDOW_DURATION):
    """The inter-frame shift as fusion.py computed it before the span refinement (commit
    dd21e4d): `estimate_kernel` over `[t_a, t_b]`, end-to-end displacement of its trajectory."""
    n = max(1, math.ceil(abs(t_b - t_a) / window_duration - 1e-9))
    est = estimate_kernel(events, min(t_a, t_b), max(t_a, t_b),
                          config=dataclasses.replace(KernelConfig(), n_windows=n))
    d = est.trajectory.displacements
    return (d[-1] - d[0]) * (1.0 if t_b > t_a else -1.0)


def shift_main(commit: str) -> None:
    rows = []
    for size, blur in (((160, 120), 20.0), ((320, 240), 40.0)):
        for group, cases, seed in (("tuned", TUNED, 1), ("held out", HELD_OUT, 2)):
            if size == (320, 240) and group == "tuned":
                continue
            for image, pattern in cases:
                q = jaxdeblur.simulate_sequence(image, pattern, n_frames=3, sensor_size=size,
                                                blur_length=blur, seed=seed)
                for i in range(2):
                    a, b = q.frames[i].t_mid, q.frames[i + 1].t_mid
                    true = q.shift(i, i + 1)
                    old = previous_shift(q.events, a, b)
                    m = fusion.interframe_motion(q.events, a, b)
                    D = m.window_times[1] - m.window_times[0]
                    v_true = q.velocity(m.window_times)
                    v_err = np.median(np.linalg.norm(m.velocities - v_true, axis=1)) / np.median(
                        np.linalg.norm(v_true, axis=1))
                    rows.append({
                        "size": list(size), "blur_px": blur, "group": group, "image": image,
                        "pattern": pattern, "seed": seed, "pair": [i, i + 1],
                        "n_events_span": int(np.diff(np.searchsorted(q.events.t, m.span))[0]),
                        "true_shift_px": [float(v) for v in true],
                        "before_error_px": float(np.hypot(*(old - true))),
                        "padded_error_px": float(np.hypot(*(np.subtract(m.initial_shift, true)))),
                        "after_error_px": float(np.hypot(*(np.subtract(m.shift, true)))),
                        "velocity_error_rel_median": float(v_err),
                        "window_s": float(D),
                        "replaced_windows": int(m.replaced.sum()),
                        "contrast_gain": m.contrast_gain,
                        "solve_s": m.timings["solve"], "refine_s": m.timings["refine"],
                    })
                    r = rows[-1]
                    print(f"{size} {group} {image}/{pattern} {i}: before {r['before_error_px']:.2f} "
                          f"padded {r['padded_error_px']:.2f} after {r['after_error_px']:.2f} px "
                          f"(refine {r['refine_s']:.2f} s)", flush=True)
    groups = {}
    for r in rows:
        groups.setdefault((tuple(r["size"]), r["group"]), []).append(r)
    summary = []
    for (size, group), rs in groups.items():
        row = {"size": list(size), "group": group, "pairs": len(rs)}
        for key in ("before", "padded", "after"):
            e = np.array([r[f"{key}_error_px"] for r in rs])
            row[key] = {"median": float(np.median(e)), "p90": float(np.quantile(e, 0.9)),
                        "max": float(e.max())}
        row["refine_s_median"] = float(np.median([r["refine_s"] for r in rs]))
        row["velocity_error_rel_max_of_medians"] = float(max(r["velocity_error_rel_median"] for r in rs))
        summary.append(row)
    out = {"command": "python benchmarks/fusion.py --shifts", "commit": commit, "summary": summary,
           "rows": rows}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "fusion_shifts.json").write_text(json.dumps(out, indent=1) + "\n")
    lines = [
        "# Inter-frame shift from events: accuracy before and after the span refinement", "",
        f"Command: `/work/venv/bin/python benchmarks/fusion.py --shifts` (commit {commit}). "
        "3-frame simulated sequences (40 ms exposures every 50 ms), shift between consecutive "
        "mid-exposures (about 25 px of path at 160x120 / 20 px blur, 50 px at 320x240 / 40 px) "
        "against the simulator's truth, default `KernelConfig()`, 5 ms windows. `before`: the "
        "previous method (one `estimate_kernel` over the two mid-exposures); `padded`: the new "
        "per-window estimate alone (span padded by one window, outlier windows replaced); "
        "`after`: with the span refinement (`interframe_motion` as shipped). \"tuned\": the "
        "sequences the refinement's settings were chosen on (seed 1); \"held out\": other "
        "images, seed 2.", "",
        "| size | group | pairs | before median / p90 / max px | padded | after | refine s (median) | velocity error (worst pair's median, rel.) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        f = lambda d: f"{d['median']:.2f} / {d['p90']:.2f} / {d['max']:.2f}"  # noqa: E731
        lines.append(f"| {r['size'][0]}x{r['size'][1]} | {r['group']} | {r['pairs']} | {f(r['before'])} | "
                     f"{f(r['padded'])} | {f(r['after'])} | {r['refine_s_median']:.2f} | "
                     f"{r['velocity_error_rel_max_of_medians']:.3f} |")
    lines += ["", "Per pair:", "", "| size | group | case | pair | before | padded | after |",
              "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['size'][0]}x{r['size'][1]} | {r['group']} | {r['image']}/{r['pattern']} | "
                     f"{r['pair'][0]}-{r['pair'][1]} | {r['before_error_px']:.2f} | {r['padded_error_px']:.2f} | "
                     f"{r['after_error_px']:.2f} |")
    lines += ["", "Refinement times include compiles (first call per shape); 2 shared cores, timings noisy."]
    (RESULTS / "fusion_shifts.md").write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, nargs=2, default=(320, 240))
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="one image per pattern")
    ap.add_argument("--shifts", action="store_true", help="inter-frame shift accuracy only")
    args = ap.parse_args()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=pathlib.Path(__file__).parent).stdout.strip()
    if args.shifts:
        shift_main(commit)
        return
    size = tuple(args.size)
    images = IMAGES[:1] if args.quick else IMAGES
    cases, rows = [], []
    ringing = None
    for pattern in PATTERNS:
        for image in images:
            t0 = time.perf_counter()
            case, q, restored, kernels, shifts_of = run_case(pattern, image, size, args.frames)
            if ringing is None:  # the first case also gets the ringing variants
                ringing = ringing_cases(q, restored, kernels, shifts_of)
                ringing_label = f"{pattern}/{image}"
            cases.append(case)
            for name, res in case["restorations"].items():
                rows.append(summary_row(f"{pattern}/{image} ({name} kernels)", res))
                print(json.dumps({k: (round(v, 2) if isinstance(v, float) else v) for k, v in rows[-1].items()}), flush=True)
            print(f"  case time {time.perf_counter() - t0:.1f} s", flush=True)
    ring_rows = []
    for name, res in ringing.items():
        ring_rows.append(summary_row(f"{ringing_label}: {name}", res))
        print(json.dumps({k: (round(v, 2) if isinstance(v, float) else v) for k, v in ring_rows[-1].items()}), flush=True)

    fuse_times = [f["fuse_s"] for c in cases for r in c["restorations"].values() for f in r["gated"]]
    solve_times = [t for c in cases for t in c["interframe_solve_s"]]
    all_gains = [g["psnr"] - u["psnr"] for c in cases for r in c["restorations"].values()
                 for g, u in zip(r["gated"], r["unfused"])]
    all_gains += [g["psnr"] - u["psnr"] for r in ringing.values() for g, u in zip(r["gated"], r["unfused"])]
    meta = {
        "command": " ".join(["python benchmarks/fusion.py", *sys.argv[1:]]),
        "commit": commit,
        "size": list(size),
        "frames": args.frames,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": __import__("os").cpu_count(),
        "versions": {m: __import__(m).__version__ for m in ("numpy", "jax", "cv2")},
    }
    summary = {
        "min_gated_gain_db": float(min(all_gains)),
        "frames_fused": len(all_gains),
        "fuse_ms_per_frame_median": 1e3 * float(np.median(fuse_times)),
        "fuse_ms_per_frame_max": 1e3 * float(np.max(fuse_times)),
        "interframe_solve_s_first": float(solve_times[0]),
        "interframe_solve_s_median_rest": float(np.median(solve_times[1:])),
        "interframe_shift_error_px_median": float(np.median([e for c in cases for e in c["interframe_shift_error_px"]])),
        "interframe_shift_error_px_max": float(np.max([e for c in cases for e in c["interframe_shift_error_px"]])),
    }
    RESULTS.mkdir(exist_ok=True)
    out = {"meta": meta, "summary": summary, "rows": rows, "ringing_rows": ring_rows,
           "cases": cases, "ringing": ringing}
    (RESULTS / "fusion.json").write_text(json.dumps(out, indent=1, default=float) + "\n")
    write_md(meta, summary, rows, ring_rows)
    print(json.dumps(summary, indent=1))


def write_md(meta, summary, rows, ring_rows) -> None:
    lines = [
        "# Frame fusion",
        "",
        f"Command: `/work/venv/bin/{meta['command']}` (commit {meta['commit']}), "
        f"{meta['size'][0]}x{meta['size'][1]}, {meta['frames']} frames per sequence (40 ms exposures "
        "every 50 ms, 40 px blur per exposure), every frame fused with its K = 1 neighbours "
        "on each side (end frames: one neighbour); inter-frame shifts from the events.",
        "",
        "PSNR in dB against the simulator's sharp mid-exposure frame, mean over the frames; "
        "`min gain` is the worst frame's fused minus unfused PSNR. `gated`: `fuse` as shipped "
        "(gate on, reference weighted 2); `naive`: same alignment (SIFT + ECC), no gate, plain "
        "average; `paper`: SIFT + RANSAC only, no gate, plain average. "
        "`used`: per frame, the neighbour frames the gate let in.",
        "",
    ]
    header = [
        "| case | unfused | gated | min gain | naive | min gain | paper | min gain | used (per frame) | ms / fused frame |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines += header

    def line(r):
        used = " ".join("{" + ",".join(map(str, u)) + "}" for u in r["used"])
        return (f"| {r['case']} | {r['unfused_psnr']:.2f} | {r['gated_psnr']:.2f} | {r['gated_min_gain']:+.2f} | "
                f"{r['naive_psnr']:.2f} | {r['naive_min_gain']:+.2f} | {r['paper_psnr']:.2f} | "
                f"{r['paper_min_gain']:+.2f} | {used} | {r['fuse_ms_median']:.0f} |")

    lines += [line(r) for r in rows]
    lines += ["", "Severe ringing (the paper's failure case, Fig. 9):", "", *header]
    lines += [line(r) for r in ring_rows]
    s = summary
    lines += [
        "",
        f"Worst gated frame over all {s['frames_fused']} fused frames: {s['min_gated_gain_db']:+.2f} dB "
        "(the issue's bound: no frame loses more than 0.2 dB).",
        "",
        f"Timing per fused frame (SIFT, matching, RANSAC, ECC, warp, gate; two neighbours): median "
        f"{s['fuse_ms_per_frame_median']:.0f} ms, max {s['fuse_ms_per_frame_max']:.0f} ms. Inter-frame "
        f"motion from events (one per consecutive pair, shared by all frames): first call "
        f"{s['interframe_solve_s_first']:.1f} s (includes compiling), then median "
        f"{s['interframe_solve_s_median_rest']:.2f} s. Inter-frame shift error against the truth: "
        f"median {s['interframe_shift_error_px_median']:.2f} px, max {s['interframe_shift_error_px_max']:.2f} px.",
        "",
        f"The machine has {meta['cpus']} cores shared with other helpers working at the same time: timings are "
        f"noisy. numpy {meta['versions']['numpy']}, jax {meta['versions']['jax']}, OpenCV {meta['versions']['cv2']}, "
        f"Python {meta['python']}.",
    ]
    (RESULTS / "fusion.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
