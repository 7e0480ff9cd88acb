"""Frame fusion: PSNR unfused vs fused per simulated sequence, the gate's decisions, timings.

    python benchmarks/fusion.py [--size 320 240] [--frames 5] [--quick]
    python benchmarks/fusion.py --shifts   (inter-frame shift accuracy only)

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
frame). Results: benchmarks/results/fusion.{json,md} (`--quick`: fusion_quick.{json,md}).

`--gate` validates the quality gate on held-out sequences (images, patterns and seeds used
neither by tests/test_fusion.py nor by this benchmark's main cases): every frame restored with
its true kernel, its estimated kernel and deliberately wrong ones; the middle frame fused with
every combination of its two neighbours' restorations; fused minus unfused PSNR counted.
Results: benchmarks/results/fusion_gate.{json,md}.

`--shifts` (`--shift-size W H` for one size) measures the inter-frame shift alone (`fusion.interframe_motion`) against the
simulator's truth, before (the previous method: one `estimate_kernel` over the two
mid-exposures, no padding, no span refinement) and after, on the sequences the refinement's
settings were chosen on ("tuned") and on others ("held out": other images, seed 2), at
160x120 / 20 px (both groups) and 320x240 / 40 px (the first four held-out cases, one per
pattern) of blur per exposure. Results:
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
from jaxdeblur import deconvolve
from jaxdeblur import KernelConfig, estimate_kernel
from jaxdeblur import psnr, ssim

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402  (benchmarks/: the record every results file carries)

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
            res = fusion.fuse(images[i], nbs, [shifts_of(j, i) for j in js],
                              config=fusion.FusionConfig(**opts))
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
            ("immunohistochemistry", "circle"), ("horse", "spiral"), ("colorwheel", "wave"),
            ("logo", "line"))


def previous_shift(events, t_a, t_b, window_duration=fusion.DEFAULT_WINDOW_DURATION):
    """The inter-frame shift as fusion.py computed it before the span refinement (commit
    dd21e4d): `estimate_kernel` over `[t_a, t_b]`, end-to-end displacement of its trajectory."""
    n = max(1, math.ceil(abs(t_b - t_a) / window_duration - 1e-9))
    est = estimate_kernel(events, min(t_a, t_b), max(t_a, t_b),
                          config=dataclasses.replace(KernelConfig(), n_windows=n))
    d = est.trajectory.displacements
    return (d[-1] - d[0]) * (1.0 if t_b > t_a else -1.0)


GATE_CASES = (("rocket", "circle", 0.0), ("moon", "wave", 0.01), ("page", "spiral", 0.0),
              ("cat", "line", 0.01), ("immunohistochemistry", "wave", 0.0),
              ("logo", "circle", 0.01), ("horse", "spiral", 0.0), ("hubble_deep_field", "line", 0.01),
              ("checkerboard", "circle", 0.01), ("colorwheel", "wave", 0.0))


def rotated(kernel: np.ndarray, angle: float) -> np.ndarray:
    """The kernel rotated by `angle` rad about its centre (a direction error)."""
    r = kernel.shape[0] // 2
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1].astype(np.float64)
    c, sn = np.cos(angle), np.sin(angle)
    out = np.maximum(ndi.map_coordinates(kernel.astype(np.float64), [(-sn * xx + c * yy) + r, (c * xx + sn * yy) + r], order=1), 0)
    return (out / out.sum()).astype(np.float32)


def gate_main(commit: str, resume: bool = False) -> None:
    from jaxdeblur import ChoConfig

    cfg = KernelConfig(max_events=8192)
    cases, fusions = [], []
    if resume and (RESULTS / "fusion_gate.json").exists():
        old = json.loads((RESULTS / "fusion_gate.json").read_text())
        cases, fusions = old["cases"], old["fusions"]
    done = {(c["image"], c["pattern"]) for c in cases}
    for image, pattern, noise in GATE_CASES:
        if (image, pattern) in done:
            continue
        t0 = time.perf_counter()
        q = jaxdeblur.simulate_sequence(image, pattern, n_frames=3, sensor_size=(160, 120),
                                        blur_length=20.0, frame_noise=noise, seed=3)
        variants = []
        for f in q.frames:
            est = estimate_kernel(q.events, f.t_begin, f.t_end, config=cfg).kernel
            variants.append({
                "true": np.asarray(deconvolve(f.blurred, f.kernel)),
                "estimated": np.asarray(deconvolve(f.blurred, est)),
                "long 10 %": np.asarray(deconvolve(f.blurred, stretched(f.kernel, 1.1))),
                "long 20 %": np.asarray(deconvolve(f.blurred, stretched(f.kernel, 1.2))),
                "rotated 20 deg": np.asarray(deconvolve(f.blurred, rotated(f.kernel, np.radians(20)))),
                "little regularisation": np.asarray(deconvolve(f.blurred, f.kernel, config=ChoConfig(lam=3e-4))),
                "not deblurred": np.clip(f.blurred, 0, 1).astype(np.float32),
            })
        mids = [f.t_mid for f in q.frames]
        steps = fusion.sequence_shifts(q.events, mids, config=cfg)
        shifts = [fusion.neighbour_shift(steps, 0, 1), fusion.neighbour_shift(steps, 2, 1)]
        if any(sh is None for sh in shifts):
            print(f"{image}/{pattern}: the events do not connect the frames; left out", flush=True)
            continue
        sharp = q.frames[1].sharp
        case = {"image": image, "pattern": pattern, "frame_noise": noise, "seed": 3,
                "shift_error_px": [float(np.hypot(*(np.subtract(shifts[0], q.shift(0, 1))))),
                                   float(np.hypot(*(np.subtract(shifts[1], q.shift(2, 1)))))],
                "variant_psnr": {name: [psnr(v[name], f.sharp) for v, f in zip(variants, q.frames)]
                                 for name in variants[0]}}
        for ref_name in ("true", "estimated", "long 10 %"):
            ref = variants[1][ref_name]
            p_ref = psnr(ref, sharp)
            # Every restoration of frame 0 beside a good frame 2 (true or estimated kernel),
            # and both neighbours bad the same way: 7 x 2 + 5 combinations.
            names = list(variants[0])
            combos = [(a, b) for a in names for b in ("true", "estimated")]
            combos += [(a, a) for a in names if a not in ("true", "estimated")]
            for n0, n2 in combos:
                    nbs = [variants[0][n0], variants[2][n2]]
                    row = {"case": f"{image}/{pattern}", "reference": ref_name, "neighbours": [n0, n2],
                           "unfused_psnr": p_ref}
                    for mode, opts in (("gated", {}), ("naive", MODES["naive"])):
                        res = fusion.fuse(ref, nbs, shifts, config=fusion.FusionConfig(**opts))
                        row[f"{mode}_gain"] = psnr(res.image, sharp) - p_ref
                        row[f"{mode}_used"] = list(res.used)
                    fusions.append(row)
        cases.append(case)
        write_gate(commit, cases, fusions)  # after every case: a partial run still reports
        g = np.array([r["gated_gain"] for r in fusions if r["case"] == f"{image}/{pattern}"])
        print(f"{image}/{pattern} noise {noise}: shift errors {np.round(case['shift_error_px'], 2).tolist()} px, "
              f"gated gain min {g.min():+.2f} mean {g.mean():+.2f} dB ({time.perf_counter() - t0:.0f} s)", flush=True)


def write_gate(commit, cases, fusions) -> None:
    g = np.array([r["gated_gain"] for r in fusions])
    nv = np.array([r["naive_gain"] for r in fusions])
    used = np.array([len(r["gated_used"]) > 0 for r in fusions])
    summary = {
        "fusions": len(fusions),
        "gated_losses_over_0.2_db": int((g < -0.2).sum()),
        "gated_min_gain_db": float(g.min()),
        "gated_mean_gain_db": float(g.mean()),
        "gated_used_any": int(used.sum()),
        "gated_mean_gain_where_used_db": float(g[used].mean()) if used.any() else 0.0,
        "gated_gain_over_0.2_db": int((g > 0.2).sum()),
        "gated_max_gain_db": float(g.max()),
        "naive_losses_over_0.2_db": int((nv < -0.2).sum()),
        "naive_min_gain_db": float(nv.min()),
        "naive_mean_gain_db": float(nv.mean()),
    }
    by = {}
    for r in fusions:
        key = (r["reference"], "good" if set(r["neighbours"]) <= {"true", "estimated"} else "some bad")
        by.setdefault(key, []).append(r)
    groups = []
    for (ref_name, kind), rs in sorted(by.items()):
        gg = np.array([r["gated_gain"] for r in rs])
        nn = np.array([r["naive_gain"] for r in rs])
        groups.append({"reference": ref_name, "neighbours": kind, "fusions": len(rs),
                       "gated_losses": int((gg < -0.2).sum()), "gated_min": float(gg.min()),
                       "gated_mean": float(gg.mean()),
                       "gated_used_any": int(sum(len(r["gated_used"]) > 0 for r in rs)),
                       "naive_losses": int((nn < -0.2).sum()), "naive_min": float(nn.min()),
                       "naive_mean": float(nn.mean())})
    out = {"command": "python benchmarks/fusion.py --gate", "commit": commit, "summary": summary,
           "groups": groups, "cases": cases, "fusions": fusions}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "fusion_gate.json").write_text(json.dumps(out, indent=1) + "\n")
    s = summary
    lines = [
        "# Fusion quality gate on held-out sequences", "",
        f"Command: `python benchmarks/fusion.py --gate` (commit {commit}). "
        f"{len(cases)} of {len(GATE_CASES)} simulated 160x120 sequences (3 frames, 40 ms exposures every 50 ms, "
        "20 px blur, seed 3) on images, patterns and seeds that neither tests/test_fusion.py nor the "
        "main benchmark uses: " + ", ".join(f"{a}/{b} (noise {c:g})" for a, b, c in GATE_CASES) + ". "
        "Every frame restored (Cho) with its true kernel, its estimated kernel (`KernelConfig(max_events=8192)`), "
        "kernels 10 % and 20 % too long, rotated 20 degrees, with 10x too little regularisation "
        "(`lam` 3e-4), and not deblurred; the middle frame, restored with its true, estimated or 10 %-long "
        "kernel, fused with each restoration of frame 0 beside a good frame 2 (true or estimated kernel) "
        "and with both neighbours bad the same way (19 combinations), shifts "
        "predicted from the events. Gain = fused minus unfused PSNR against the sharp mid-exposure frame. "
        "`gated`: `fuse` as shipped; `naive`: no gate, plain average.", "",
        f"- fusions: {s['fusions']}; gated losses of more than 0.2 dB: **{s['gated_losses_over_0.2_db']}** "
        f"(worst {s['gated_min_gain_db']:+.2f} dB); naive: {s['naive_losses_over_0.2_db']} (worst {s['naive_min_gain_db']:+.2f} dB)",
        f"- gated: a neighbour used in {s['gated_used_any']} fusions, mean gain there {s['gated_mean_gain_where_used_db']:+.2f} dB; "
        f"gains above 0.2 dB in {s['gated_gain_over_0.2_db']} (best {s['gated_max_gain_db']:+.2f} dB); mean over all "
        f"{s['gated_mean_gain_db']:+.2f} dB (naive {s['naive_mean_gain_db']:+.2f} dB)", "",
        "| reference | neighbours | fusions | gated losses > 0.2 dB | gated worst | gated mean | gated used any | naive losses | naive worst | naive mean |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in groups:
        lines.append(f"| {r['reference']} | {r['neighbours']} | {r['fusions']} | {r['gated_losses']} | {r['gated_min']:+.2f} | "
                     f"{r['gated_mean']:+.2f} | {r['gated_used_any']} | {r['naive_losses']} | {r['naive_min']:+.2f} | {r['naive_mean']:+.2f} |")
    lines += ["", "`good` neighbours: both restored with the true or the estimated kernel; `some bad`: at least one "
              "with a wrong kernel, too little regularisation or not deblurred.", "",
              "Per sequence: inter-frame shift errors (px) and each variant's PSNR are in the JSON."]
    (RESULTS / "fusion_gate.md").write_text("\n".join(lines) + "\n")


def shift_main(commit: str, only=None, held_out_only=False) -> None:
    rows = []
    stem = "fusion_shifts" if only is None else f"fusion_shifts_{only[0]}x{only[1]}"
    for size, blur in (((160, 120), 20.0), ((320, 240), 40.0)):
        if only is not None and size != only:
            continue
        for group, cases, seed in (("tuned", TUNED, 1), ("held out", HELD_OUT, 2)):
            if (size == (320, 240) or held_out_only) and group == "tuned":
                continue
            if size == (320, 240):
                cases = cases[:4]  # one per pattern (time)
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
    command = "python benchmarks/fusion.py --shifts" + ("" if only is None else f" --shift-size {only[0]} {only[1]}") + (
        " --held-out-only" if held_out_only else "")
    out = {"command": command, "commit": commit, "summary": summary,
           "rows": rows}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{stem}.json").write_text(json.dumps(out, indent=1) + "\n")
    lines = [
        "# Inter-frame shift from events: accuracy before and after the span refinement", "",
        f"Command: `{command}` (commit {commit}). "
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
    (RESULTS / f"{stem}.md").write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, nargs=2, default=(320, 240))
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="one image per pattern")
    ap.add_argument("--shifts", action="store_true", help="inter-frame shift accuracy only")
    ap.add_argument("--gate", action="store_true", help="quality gate on held-out sequences only")
    ap.add_argument("--held-out-only", action="store_true", help="--shifts: skip the tuned group")
    ap.add_argument("--resume", action="store_true", help="--gate: keep the cases already in the results")
    ap.add_argument("--shift-size", type=int, nargs=2, default=None,
                    help="--shifts: one size only (results fusion_shifts_WxH.{json,md})")
    args = ap.parse_args()
    _common.record_on_exit()  # the command, commit, tree, versions and load in every results file
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=pathlib.Path(__file__).parent).stdout.strip()
    if args.shifts:
        shift_main(commit, None if args.shift_size is None else tuple(args.shift_size),
                   held_out_only=args.held_out_only)
        return
    if args.gate:
        gate_main(commit, resume=args.resume)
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
    stem = "fusion_quick" if args.quick else "fusion"  # a quick run keeps the full results
    (RESULTS / f"{stem}.json").write_text(json.dumps(out, indent=1, default=float) + "\n")
    write_md(meta, summary, rows, ring_rows, stem)
    print(json.dumps(summary, indent=1))


def write_md(meta, summary, rows, ring_rows, stem="fusion") -> None:
    lines = [
        "# Frame fusion",
        "",
        f"Command: `{meta['command']}` (commit {meta['commit']}), "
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
    (RESULTS / f"{stem}.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
