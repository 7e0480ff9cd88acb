"""Non-blind deconvolution benchmark: accuracy, noise-adaptive defaults, saturation,
kernel-error robustness and speed, with scikit-image side by side.

    python benchmarks/deconvolution.py            # full run (about 15-25 min on 2 busy cores)
    python benchmarks/deconvolution.py --quick    # smoke variant (a few minutes)

Writes benchmarks/results/deconvolution.json, deconvolution.md and the figures
deconvolution_saturation.png and deconvolution_robustness.png (deconvolution_quick.* for
--quick). Frames: scikit-image sample images, 320x240 (346x260 and 1000x1000 for speed), blurred
by valid-mode convolution of a LARGER sharp image (the border carries real scene content) with
circle, wave and spiral path kernels of 30-60 px path length (the shapes of
`jaxdeblur.simulate`, rasterised by `tests/helpers/synthetic.py`). PSNR is
on the full frame (no border crop) against the sharp crop, unless a column says otherwise.
"""

import argparse
import json
import os
import pathlib
import platform
import subprocess
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the synthetic frames the tests use

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import scipy  # noqa: E402
import skimage  # noqa: E402
import skimage.color  # noqa: E402
import skimage.data  # noqa: E402
import skimage.restoration  # noqa: E402
import skimage.transform  # noqa: E402

import jaxdeblur  # noqa: E402
from jaxdeblur import _deconv  # noqa: E402
from helpers import synthetic as syn  # noqa: E402
from jaxdeblur._deconv import _noise  # noqa: E402
from jaxdeblur import psnr, ssim  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402  (benchmarks/: the record every results file carries)

RESULTS = ROOT / "benchmarks" / "results"
PATTERN_NAMES = ("circle", "wave", "spiral")
ACC_PATHS = tuple((p, L) for p in PATTERN_NAMES for L in (30.0, 60.0))  # path length, px
CALIB_PATHS = tuple((p, 45.0) for p in PATTERN_NAMES)
TEST_FRAMES = (("astronaut", "circle", 60.0), ("camera", "wave", 45.0), ("brick", "spiral", 60.0))
TEST_SCENES = ("astronaut", "brick", "camera")  # the scenes tests/test_deconv.py uses
OTHER_SCENES = ("gravel", "grass")
CALIB_SCENES = ("gravel", "coffee", "rocket", "grass")  # disjoint from the test scenes
NOISE_LEVELS = (("clean 16-bit", 0.0, 16), ("clean 8-bit", 0.0, 8), ("0.0025 8-bit", 0.0025, 8),
                ("0.005 8-bit", 0.005, 8), ("0.01 8-bit", 0.01, 8), ("0.02 8-bit", 0.02, 8))
LAM_GRID = {
    "cho": (2e-5, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3),
    "hyperlaplacian": (3e-6, 1e-5, 3e-5, 1e-4, 3e-4, 1e-3),
    "wiener": (3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2),
}
CONFIG = {"cho": _deconv.ChoConfig, "hyperlaplacian": _deconv.HyperLaplacianConfig,
          "wiener": _deconv.WienerConfig}


def source(name: str, min_shape=(0, 0)) -> np.ndarray:
    a = getattr(skimage.data, name)()
    if a.ndim == 3:
        a = skimage.color.rgb2gray(a[..., :3])
    a = skimage.util.img_as_float(a)
    if a.shape[0] < min_shape[0] or a.shape[1] < min_shape[1]:
        f = max(min_shape[0] / a.shape[0], min_shape[1] / a.shape[1])
        a = skimage.transform.resize(a, (int(np.ceil(a.shape[0] * f)), int(np.ceil(a.shape[1] * f))),
                                     order=3, anti_aliasing=False)
    return a


def frame(scene, pattern, length, noise, bits, *, shape=(240, 320), seed=0, offset=(100, 80)):
    k = syn.path_kernel(pattern, length)
    big = source(scene, (shape[0] + k.shape[0] + offset[0], shape[1] + k.shape[1] + offset[1]))
    blurred, sharp = syn.blurred_frame(big, k, shape, offset=offset)
    return syn.degrade(blurred, noise, bits=bits, seed=seed), sharp, k


def gain(out, sharp, blurred):
    return psnr(out, sharp) - psnr(blurred, sharp)


def sk_wiener_best(b, k, sharp):
    """scikit-image's wiener with its balance chosen per frame AGAINST THE TRUTH (an oracle)."""
    best = -np.inf
    for bal in (1e-3, 3e-3, 1e-2, 3e-2, 1e-1):
        out = np.clip(skimage.restoration.wiener(b.astype(np.float64), k, bal), 0, 1)
        best = max(best, psnr(out, sharp))
    return best


def sk_rl_best(b, k, sharp):
    best = -np.inf
    for it in (10, 30):
        out = skimage.restoration.richardson_lucy(b.astype(np.float64), k, num_iter=it, clip=True)
        best = max(best, psnr(out, sharp))
    return best


# ----------------------------------------------------------------------------------- accuracy
def accuracy(scenes, levels):
    rows = []
    for label, noise, bits in levels:
        for i, scene in enumerate(scenes):
            for j, (pattern, length) in enumerate(ACC_PATHS):
                b, s, k = frame(scene, pattern, length, noise, bits, seed=10 * i + j)
                row = {"noise": label, "scene": scene, "pattern": pattern, "path_px": length,
                       "input": psnr(b, s), "input_ssim": ssim(b, s),
                       "noise_estimate": _deconv.estimate_noise(b, k)}
                for m in ("cho", "hyperlaplacian", "wiener", "rl"):
                    out = np.asarray(jaxdeblur.deconvolve(b, k, method=m))
                    row[m] = psnr(out, s)
                    row[m + "_ssim"] = ssim(out, s)
                    row[m + "_border16"] = _band_psnr(out, s, 16)
                row["input_border16"] = _band_psnr(b, s, 16)
                row["skimage_wiener_oracle"] = sk_wiener_best(b, k, s)
                row["skimage_rl_best"] = sk_rl_best(b, k, s)
                skw = np.clip(skimage.restoration.wiener(b.astype(np.float64), k, 1e-2), 0, 1)
                row["skimage_wiener_border16"] = _band_psnr(skw, s, 16)
                skr = skimage.restoration.richardson_lucy(b.astype(np.float64), k, num_iter=30)
                row["skimage_rl_border16"] = _band_psnr(skr, s, 16)
                rows.append(row)
                print(f"  {label:13s} {scene:9s} {pattern:6s} input {row['input']:.2f} "
                      f"cho {row['cho']:.2f} hl {row['hyperlaplacian']:.2f} "
                      f"wiener {row['wiener']:.2f} rl {row['rl']:.2f} "
                      f"| skimage wiener* {row['skimage_wiener_oracle']:.2f} "
                      f"rl {row['skimage_rl_best']:.2f}", flush=True)
    return rows


def _band_psnr(out, sharp, width):
    """PSNR over the `width`-px band along the frame's edges only."""
    m = np.ones(sharp.shape, bool)
    m[width:-width, width:-width] = False
    mse = np.mean((np.asarray(out, np.float64)[m] - sharp[m]) ** 2)
    return float(10 * np.log10(1.0 / mse))


# -------------------------------------------------------------------------------- calibration
def calibrate(scenes, levels, methods):
    """PSNR gain over the lam grid at each noise level; the best lam and the rule's loss."""
    frames = {}
    for label, noise, bits in levels:
        frames[label] = [frame(sc, p, e, noise, bits, seed=100 + 10 * i + j)
                         for i, sc in enumerate(scenes)
                         for j, (p, e) in enumerate(CALIB_PATHS)]
    out = {}
    for m in methods:
        out[m] = []
        for label, noise, bits in levels:
            fr = frames[label]
            est = float(np.median([_deconv.estimate_noise(b, k) for b, _, k in fr]))
            gains = {}
            for lam in LAM_GRID[m]:
                cfg = CONFIG[m](lam=lam)
                if m == "cho":
                    cfg = CONFIG[m](lam=lam, sigma=_noise.cho_sigma(est))
                gains[lam] = float(np.mean([gain(np.asarray(jaxdeblur.deconvolve(b, k, method=m, config=cfg)), s, b)
                                            for b, s, k in fr]))
            rule = float(np.mean([gain(np.asarray(jaxdeblur.deconvolve(b, k, method=m)), s, b)
                                  for b, s, k in fr]))
            best = max(gains, key=gains.get)
            rule_lam = _noise.loglinear(est, _noise.LAM_TABLES[m])
            out[m].append({"noise": label, "noise_estimate": est, "gains": gains, "best_lam": best,
                           "best_gain": gains[best], "rule_lam": rule_lam, "rule_gain": rule})
            print(f"  {m:14s} {label:13s} est {est:.4f} best lam {best:g} ({gains[best]:.2f} dB) "
                  f"rule lam {rule_lam:.2g} ({rule:.2f} dB) | "
                  + " ".join(f"{lam:g}:{g:.2f}" for lam, g in gains.items()), flush=True)
    if "cho" in methods:
        # Cho's inlier sigma: the rule's value against the paper's 5/255 and a wider one.
        out["cho_sigma"] = []
        for label, noise, bits in levels:
            if noise < 0.01:
                continue
            fr = frames[label]
            est = float(np.median([_deconv.estimate_noise(b, k) for b, _, k in fr]))
            row = {"noise": label, "noise_estimate": est, "gains": {}}
            for name, sig in (("5/255", 5 / 255), ("rule max(5/255, 2 noise)", _noise.cho_sigma(est)),
                              ("4 noise", 4 * est)):
                g = [gain(np.asarray(jaxdeblur.deconvolve(b, k, config=_deconv.ChoConfig(sigma=sig))), s, b)
                     for b, s, k in fr]
                row["gains"][name] = float(np.mean(g))
            out["cho_sigma"].append(row)
            print(f"  cho sigma {label}: " + ", ".join(f"{n} {g:.2f}" for n, g in row["gains"].items()),
                  flush=True)
    return out


def iterations():
    """Cho's default iteration counts against the paper's 15 x 25, on the test frames."""
    rows = []
    for label, noise, bits in (NOISE_LEVELS[0], NOISE_LEVELS[4]):
        for i, (sc, p, e) in enumerate(TEST_FRAMES):
            b, s, k = frame(sc, p, e, noise, bits, seed=300 + i)
            lam = _noise.loglinear(_deconv.estimate_noise(b, k), _noise.CHO_LAM)
            row = {"noise": label, "frame": f"{sc} {p} {e:g} px", "input": psnr(b, s)}
            for name, cfg in (("default", _deconv.ChoConfig()), ("paper 15x25", _deconv.ChoConfig.paper(lam))):
                jaxdeblur.deconvolve(b, k, config=cfg).block_until_ready()
                t0 = time.perf_counter()
                out = np.asarray(jaxdeblur.deconvolve(b, k, config=cfg))
                row[name] = psnr(out, s)
                row[name + "_s"] = time.perf_counter() - t0
            rows.append(row)
            print(f"  {label} {row['frame']}: default {row['default']:.2f} ({row['default_s']:.2f} s), "
                  f"paper {row['paper 15x25']:.2f} ({row['paper 15x25_s']:.2f} s)", flush=True)
    return rows


# --------------------------------------------------------------------------------- saturation
def saturation_scene(seed=3):
    rng = np.random.default_rng(seed)
    big = source("astronaut") * 0.6
    h, w = big.shape
    yy, xx = np.mgrid[0:h, 0:w]
    for _ in range(25):
        cy, cx = rng.uniform(60, h - 60), rng.uniform(60, w - 60)
        amp, rad = rng.uniform(4, 8), rng.uniform(2, 3.5)
        big = big + amp * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * rad**2))
    k = syn.path_kernel("spiral", 40)
    b, s = syn.blurred_frame(big, k, offset=(100, 80))
    return syn.degrade(np.clip(b, 0, 1), 0.0, bits=8), np.clip(s, 0, 1), k


def halo_psnr(out, sharp, blurred):
    """PSNR within 3..15 px of the saturated blurred pixels (where ringing halos sit)."""
    import scipy.ndimage as ndi

    sat = blurred >= 1.0
    near = ndi.binary_dilation(sat, iterations=15) & ~ndi.binary_dilation(sat, iterations=3)
    mse = np.mean((np.asarray(out, np.float64)[near] - sharp[near]) ** 2)
    return float(10 * np.log10(1.0 / mse))


def saturation(fig_path):
    b, s, k = saturation_scene()
    res = {"saturated_fraction": float(np.mean(b >= 1.0)), "input": psnr(b, s)}
    outs = {}
    for name, cfg in (("with outliers", _deconv.ChoConfig()),
                      ("without outliers", _deconv.ChoConfig(outliers=False))):
        out = np.asarray(jaxdeblur.deconvolve(b, k, config=cfg))
        outs[name] = out
        res[name] = {"psnr": psnr(out, s), "halo_psnr": halo_psnr(out, s, b), "ssim": ssim(out, s)}
    res["input_halo_psnr"] = halo_psnr(b, s, b)
    print(f"  saturated {res['saturated_fraction']:.3%}: input {res['input']:.2f}, "
          f"with {res['with outliers']['psnr']:.2f} (halo {res['with outliers']['halo_psnr']:.2f}), "
          f"without {res['without outliers']['psnr']:.2f} "
          f"(halo {res['without outliers']['halo_psnr']:.2f})", flush=True)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(2, 4, figsize=(16, 7.5))
        panels = [("blurred (8-bit, clipped)", b), ("Cho without outlier handling", outs["without outliers"]),
                  ("Cho with outlier handling", outs["with outliers"]), ("sharp (clipped)", s)]
        r0, c0 = 60, 90
        for i, (title, im) in enumerate(panels):
            ax[0, i].imshow(im, cmap="gray", vmin=0, vmax=1)
            ax[0, i].add_patch(matplotlib.patches.Rectangle((c0, r0), 120, 90, fill=False, ec="r"))
            extra = f" {psnr(im, s):.2f} dB" if i < 3 else ""
            ax[0, i].set_title(title + extra)
            ax[1, i].imshow(im[r0:r0 + 90, c0:c0 + 120], cmap="gray", vmin=0, vmax=1)
            ax[1, i].set_title("zoom")
        for a in ax.ravel():
            a.axis("off")
        fig.tight_layout()
        fig.savefig(fig_path, dpi=80)
        plt.close(fig)
        res["figure"] = fig_path.name
    except ImportError:
        res["figure"] = None
    return res


# ---------------------------------------------------------------------------------- robustness
def _shift_kernel(k, dx):
    """Kernel displaced by `dx` px along columns (bilinear), size grown to keep it whole."""
    import scipy.ndimage as ndi

    pad = int(np.ceil(abs(dx))) + 1
    kp = np.pad(k, pad)
    out = ndi.shift(kp, (0.0, dx), order=1)
    out = np.maximum(out, 0)
    return (out / out.sum()).astype(np.float32)


def robustness(fig_path):
    frames = [frame(sc, p, e, 0.01, 8, seed=200 + i) for i, (sc, p, e) in enumerate(TEST_FRAMES)]
    scales = (0.8, 0.9, 0.95, 1.0, 1.05, 1.1, 1.2)
    shifts = (0.0, 0.5, 1.0, 2.0)
    res = {"frames": [f"{sc} {p} {e:g} px" for sc, p, e in TEST_FRAMES], "noise": "0.01 8-bit",
           "length": {}, "shift": {}}
    for m in ("cho", "hyperlaplacian"):
        res["length"][m] = []
        for f in scales:
            g = []
            for (b, s, _), (sc, p, e) in zip(frames, TEST_FRAMES):
                k = syn.path_kernel(p, e * f)
                g.append(gain(np.asarray(jaxdeblur.deconvolve(b, k, method=m)), s, b))
            res["length"][m].append(float(np.mean(g)))
        res["shift"][m] = []
        for dx in shifts:
            g = [gain(np.asarray(jaxdeblur.deconvolve(b, _shift_kernel(k, dx), method=m)), s, b)
                 for b, s, k in frames]
            res["shift"][m].append(float(np.mean(g)))
        print(f"  {m}: length x{scales}: " + " ".join(f"{v:.2f}" for v in res["length"][m])
              + f" | shift {shifts} px: " + " ".join(f"{v:.2f}" for v in res["shift"][m]), flush=True)
    res["scales"], res["shifts_px"] = list(scales), list(shifts)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        for m in ("cho", "hyperlaplacian"):
            ax[0].plot(scales, res["length"][m], "o-", label=m)
            ax[1].plot(shifts, res["shift"][m], "o-", label=m)
        ax[0].set_xlabel("kernel path length / true length")
        ax[1].set_xlabel("kernel displacement (px, along x)")
        for a in ax:
            a.set_ylabel("PSNR gain over input (dB)")
            a.grid(True)
            a.legend()
        fig.suptitle("Kernel error robustness (noise 0.01, 8-bit; mean of 3 frames)")
        fig.tight_layout()
        fig.savefig(fig_path, dpi=80)
        plt.close(fig)
        res["figure"] = fig_path.name
    except ImportError:
        res["figure"] = None
    return res


# --------------------------------------------------------------------------------------- speed
def _time(fn, repeats):
    """Wall and process CPU time. The jitted solves run on one thread (measured: CPU time equals
    wall time on an idle core, and batching FFTs did not spread them), so on a shared machine
    the process CPU time is the better estimate of the wall time on a quiet one."""

    def once():
        t0, c0 = time.perf_counter(), time.process_time()
        r = fn()
        if hasattr(r, "block_until_ready"):
            r.block_until_ready()
        return r, time.perf_counter() - t0, time.process_time() - c0

    r, first, _ = once()
    ts, cs = [], []
    for _ in range(repeats):
        r, t, c = once()
        ts.append(t)
        cs.append(c)
    ts = np.asarray(ts)
    return r, {"first_call_s": first, "compile_s_approx": first - float(np.median(ts)),
               "median_s": float(np.median(ts)), "min_s": float(ts.min()),
               "iqr_s": float(np.percentile(ts, 75) - np.percentile(ts, 25)),
               "cpu_median_s": float(np.median(cs)), "repeats": repeats}


def speed(repeats, big):
    res = []
    cases = [("346x260", (260, 346), (50, 50))]
    if big:
        cases.append(("1000x1000 (1 MP)", (1000, 1000), (30, 30)))
    for label, shape, off in cases:
        b, s, k = frame("astronaut", "spiral", 60.0, 0.005, 8, shape=shape, offset=off)
        bj = jnp.asarray(b)
        entries = [(f"jaxdeblur {m}", (lambda m=m: jaxdeblur.deconvolve(bj, k, method=m)))
                   for m in ("cho", "hyperlaplacian", "wiener", "rl")]
        entries.insert(1, ("jaxdeblur cho, ChoConfig.fast()",
                           lambda: jaxdeblur.deconvolve(bj, k, config=_deconv.ChoConfig.fast())))
        b64 = b.astype(np.float64)
        entries += [
            ("skimage wiener (balance 0.01)", lambda: skimage.restoration.wiener(b64, k, 1e-2)),
            ("skimage richardson_lucy (30 it)",
             lambda: skimage.restoration.richardson_lucy(b64, k, num_iter=30)),
        ]
        for name, fn in entries:
            if big and label.startswith("1000") and ("rl" in name.split()[-1] or "richardson" in name) and repeats > 3:
                reps = 3
            else:
                reps = repeats if not label.startswith("1000") else max(3, repeats // 3)
            out, t = _time(fn, reps)
            out = np.clip(np.asarray(out), 0, 1)
            row = {"frame": label, "method": name, "psnr": psnr(out, s), "input": psnr(b, s), **t}
            res.append(row)
            print(f"  {label:16s} {name:32s} median {t['median_s'] * 1e3:8.1f} ms "
                  f"(cpu {t['cpu_median_s'] * 1e3:8.1f} ms) "
                  f"(first call {t['first_call_s']:.2f} s) PSNR {row['psnr']:.2f} "
                  f"(input {row['input']:.2f})", flush=True)
    return res


# ----------------------------------------------------------------------------------- reporting
def metadata():
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                                capture_output=True, text=True).stdout.strip()
    except OSError:
        commit = "?"
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {"jax": jax.__version__, "numpy": np.__version__, "scipy": scipy.__version__,
            "skimage": skimage.__version__, "python": platform.python_version(),
            "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "devices": [str(d) for d in jax.devices()], "commit": commit,
            "load_average_at_start": load}


def markdown(res, cmd):
    L = [f"# Deconvolution benchmark\n", f"Command: `{cmd}`  ", f"Commit {res['meta']['commit']}, "
         f"jax {res['meta']['jax']}, scikit-image {res['meta']['skimage']}, "
         f"{res['meta']['cores']} cores ({res['meta']['cpu']}), load average at start "
         f"{res['meta']['load_average_at_start']}.  ",
         "The machine was shared with other jobs while this ran: timings are noisy upper bounds.\n",
         *[f"Sections {', '.join(r['sections'])} re-run with `--only` at commit {r['commit']} "
           f"(load average {r['load_average_at_start']}).\n" for r in res.get("reruns", [])],
         "PSNR in dB on the FULL 320x240 frame (no border crop) against the sharp mid-exposure "
         "crop; frames blurred by valid-mode convolution of a larger sharp image, so the border "
         "carries real content. jaxdeblur methods run with their defaults (noise-adaptive lam, "
         "sigma). `skimage wiener*` is scikit-image's `wiener` with its balance picked per frame "
         "against the ground truth (an oracle, so flattering to it); `skimage RL` the better of "
         "`richardson_lucy` with 10 and 30 iterations (also chosen against the truth).\n"]
    if res.get("accuracy"):
        L.append("## Accuracy with the true kernel\n")
        L.append("| noise | scene | path | input | cho | hyper-Laplacian | wiener | rl | skimage wiener* | skimage RL | cho - best skimage |")
        L.append("|---|---|---|---|---|---|---|---|---|---|---|")
        for r in res["accuracy"]:
            best_sk = max(r["skimage_wiener_oracle"], r["skimage_rl_best"])
            L.append(f"| {r['noise']} | {r['scene']} | {r['pattern']} {r['path_px']:.0f} px | "
                     f"{r['input']:.2f} | {r['cho']:.2f} | {r['hyperlaplacian']:.2f} | "
                     f"{r['wiener']:.2f} | {r['rl']:.2f} | {r['skimage_wiener_oracle']:.2f} | "
                     f"{r['skimage_rl_best']:.2f} | {r['cho'] - best_sk:+.2f} |")
        L.append("")
        L.append("Gain over input (dB), mean / min over frames:\n")
        L.append("| noise | scenes | cho | hyper-Laplacian | wiener | rl | skimage wiener* | skimage RL |")
        L.append("|---|---|---|---|---|---|---|---|")
        for label in dict.fromkeys(r["noise"] for r in res["accuracy"]):
            for group, names in (("test scenes", TEST_SCENES), ("other scenes", OTHER_SCENES)):
                rows = [r for r in res["accuracy"] if r["noise"] == label and r["scene"] in names]
                if not rows:
                    continue
                cells = []
                for key in ("cho", "hyperlaplacian", "wiener", "rl", "skimage_wiener_oracle",
                            "skimage_rl_best"):
                    g = np.array([r[key] - r["input"] for r in rows])
                    cells.append(f"{g.mean():+.2f} / {g.min():+.2f}")
                L.append(f"| {label} | {group} ({', '.join(names)}) | " + " | ".join(cells) + " |")
        L.append("")
        L.append("Issue targets, frames meeting each (Cho / hyper-Laplacian):\n")
        L.append("| target | scenes | cho | hyper-Laplacian | frames missing it (cho) |")
        L.append("|---|---|---|---|---|")
        for label, need in (("clean 16-bit", 10.0), ("0.01 8-bit", 7.0)):
            for group, names in (("test scenes", TEST_SCENES), ("other scenes", OTHER_SCENES)):
                rows = [r for r in res["accuracy"] if r["noise"] == label and r["scene"] in names]
                if not rows:
                    continue
                ok = {m: sum(r[m] - r["input"] >= need for r in rows) for m in ("cho", "hyperlaplacian")}
                miss = ", ".join(f"{r['scene']} {r['pattern']} {r['path_px']:.0f} ({r['cho'] - r['input']:+.1f})"
                                 for r in rows if r["cho"] - r["input"] < need) or "none"
                L.append(f"| input +{need:g} dB, {label} | {group} | {ok['cho']}/{len(rows)} | "
                         f"{ok['hyperlaplacian']}/{len(rows)} | {miss} |")
        rows = res["accuracy"]
        ok = {m: sum(r[m] >= max(r["skimage_wiener_oracle"], r["skimage_rl_best"]) + 2 for r in rows)
              for m in ("cho", "hyperlaplacian")}
        L.append(f"| best scikit-image +2 dB | all | {ok['cho']}/{len(rows)} | "
                 f"{ok['hyperlaplacian']}/{len(rows)} | |")
        L.append("")
        L.append("Border (PSNR over the 16-px band along the frame's edges, mean over frames):\n")
        L.append("| noise | input | cho | hyper-Laplacian | wiener | rl | skimage wiener (0.01) | skimage RL (30) |")
        L.append("|---|---|---|---|---|---|---|---|")
        for label in dict.fromkeys(r["noise"] for r in res["accuracy"]):
            rows = [r for r in res["accuracy"] if r["noise"] == label]
            keys = ("input", "cho", "hyperlaplacian", "wiener", "rl", "skimage_wiener", "skimage_rl")
            cells = [f"{np.mean([r[k + '_border16'] for r in rows]):.2f}" for k in keys]
            L.append(f"| {label} | " + " | ".join(cells) + " |")
        L.append("")
    if res.get("calibration"):
        L.append("## Noise-adaptive defaults\n")
        L.append("Rule: `lam = interp_loglog(estimate_noise(frame), table)` per method "
                 "(`jaxdeblur/_deconv/_noise.py`), Cho's `sigma = max(5/255, 2 * noise)`. "
                 f"Measured on scenes {', '.join(CALIB_SCENES)} (not the test scenes) x circle, "
                 "wave and spiral paths of 45 px. Mean PSNR gain (dB) per lam; `rule` is the "
                 "default's gain.\n")
        for m, rows in res["calibration"].items():
            if m == "cho_sigma":
                continue
            grid = list(rows[0]["gains"])
            L.append(f"**{m}**\n")
            L.append("| noise | estimated | " + " | ".join(f"lam {float(g):g}" for g in grid)
                     + " | best lam | rule lam | rule gain | loss vs best |")
            L.append("|---|---|" + "---|" * len(grid) + "---|---|---|---|")
            for r in rows:
                cells = " | ".join(f"{r['gains'][g]:.2f}" for g in grid)
                L.append(f"| {r['noise']} | {r['noise_estimate']:.4f} | {cells} | {r['best_lam']:g} | "
                         f"{r['rule_lam']:.2g} | {r['rule_gain']:.2f} | "
                         f"{r['best_gain'] - r['rule_gain']:.2f} |")
            L.append("")
    if res.get("calibration", {}).get("cho_sigma"):
        L.append("**Cho's inlier sigma** (mean gain, dB, rule lam):\n")
        rows = res["calibration"]["cho_sigma"]
        names = list(rows[0]["gains"])
        L.append("| noise | " + " | ".join(names) + " |")
        L.append("|---|" + "---|" * len(names))
        for r in rows:
            L.append(f"| {r['noise']} | " + " | ".join(f"{r['gains'][n]:.2f}" for n in names) + " |")
        L.append("")
    if res.get("iterations"):
        L.append("## Cho iteration counts: default (10 x 15 + 10 PCG) vs the paper's (15 x 25 + 25)\n")
        L.append("| noise | frame | input | default | time (s) | paper | time (s) |")
        L.append("|---|---|---|---|---|---|---|")
        for r in res["iterations"]:
            L.append(f"| {r['noise']} | {r['frame']} | {r['input']:.2f} | {r['default']:.2f} | "
                     f"{r['default_s']:.2f} | {r['paper 15x25']:.2f} | {r['paper 15x25_s']:.2f} |")
        L.append("")
    if res.get("saturation"):
        s = res["saturation"]
        L.append("## Saturation (outlier handling)\n")
        L.append(f"Dark textured scene with 25 bright lights, spiral path 40 px long, 8-bit, "
                 f"{s['saturated_fraction']:.2%} of blurred pixels clipped. Halo = PSNR 3-15 px "
                 f"around the clipped pixels. Figure: `{s.get('figure')}`.\n")
        L.append("| | PSNR | halo PSNR | SSIM |")
        L.append("|---|---|---|---|")
        L.append(f"| input | {s['input']:.2f} | {s['input_halo_psnr']:.2f} | |")
        for k in ("without outliers", "with outliers"):
            L.append(f"| Cho {k} | {s[k]['psnr']:.2f} | {s[k]['halo_psnr']:.2f} | {s[k]['ssim']:.3f} |")
        L.append("")
    if res.get("robustness"):
        r = res["robustness"]
        L.append("## Kernel error robustness\n")
        L.append(f"Mean PSNR gain over input on {', '.join(r['frames'])} ({r['noise']}), "
                 f"deconvolved with a wrong kernel. Figure: `{r.get('figure')}`.\n")
        L.append("| path length x | " + " | ".join(f"{v:g}" for v in r["scales"]) + " |")
        L.append("|---|" + "---|" * len(r["scales"]))
        for m in r["length"]:
            L.append(f"| {m} | " + " | ".join(f"{v:.2f}" for v in r["length"][m]) + " |")
        L.append("")
        L.append("| displacement (px) | " + " | ".join(f"{v:g}" for v in r["shifts_px"]) + " |")
        L.append("|---|" + "---|" * len(r["shifts_px"]))
        for m in r["shift"]:
            L.append(f"| {m} | " + " | ".join(f"{v:.2f}" for v in r["shift"][m]) + " |")
        L.append("")
    if res.get("speed"):
        L.append("## Speed\n")
        L.append("Grey frame, spiral 60 px path (51 px kernel, zero-padded to 55 px, the most its 320x400 FFT grid holds), noise 0.005 8-bit; steady "
                 "state = median of repeats after a warm-up call; `first call` includes tracing "
                 "and XLA compilation. Targets: Cho 346x260 <= 0.5 s, Wiener <= 20 ms, "
                 "Cho 1 MP <= 5 s.\n")
        L.append("`cpu` is the process CPU time per call (median): the solves are single-threaded, "
                 "so on a busy machine it estimates the quiet-machine wall time better than the "
                 "wall clock does. scikit-image's `wiener` is one zero-padded FFT filter (no "
                 "boundary handling), so it is faster and much less accurate.\n")
        L.append("| frame | method | median wall (ms) | min wall (ms) | IQR (ms) | median cpu (ms) | first call (s) | PSNR | input |")
        L.append("|---|---|---|---|---|---|---|---|---|")
        for r in res["speed"]:
            L.append(f"| {r['frame']} | {r['method']} | {r['median_s'] * 1e3:.1f} | "
                     f"{r['min_s'] * 1e3:.1f} | {r['iqr_s'] * 1e3:.1f} | {r['cpu_median_s'] * 1e3:.1f} | "
                     f"{r['first_call_s']:.2f} | {r['psnr']:.2f} | {r['input']:.2f} |")
        L.append("")
    return "\n".join(L)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fast smoke variant")
    ap.add_argument("--report-only", metavar="JSON", help="rewrite the Markdown from a results JSON")
    ap.add_argument("--only", default="accuracy,calibration,iterations,saturation,robustness,speed",
                    help="comma-separated sections to run")
    args = ap.parse_args()
    _common.record_on_exit()  # the command, commit, tree, versions and load in every results file
    if args.report_only:
        path = pathlib.Path(args.report_only)
        res = json.loads(path.read_text())
        cmd = "python benchmarks/deconvolution.py" + (" --quick" if res.get("quick") else "")
        path.with_suffix(".md").write_text(markdown(res, cmd))
        return
    sections = set(args.only.split(","))
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = "deconvolution_quick" if args.quick else "deconvolution"
    partial = args.only != ap.get_default("only")
    previous = RESULTS / f"{stem}.json"
    if partial and previous.exists():
        # --only re-runs some sections into the existing results (meta says which, when).
        res = json.loads(previous.read_text())
        res.setdefault("reruns", []).append({"sections": sorted(sections), **metadata()})
    else:
        res = {"meta": metadata(), "quick": args.quick}
    t0 = time.perf_counter()
    if "accuracy" in sections:
        print("accuracy", flush=True)
        if args.quick:
            res["accuracy"] = accuracy(TEST_SCENES[:1], [NOISE_LEVELS[0], NOISE_LEVELS[4]])
        else:
            res["accuracy"] = accuracy(TEST_SCENES + OTHER_SCENES,
                                       [NOISE_LEVELS[0], NOISE_LEVELS[4]])
    if "calibration" in sections:
        print("calibration", flush=True)
        if args.quick:
            res["calibration"] = calibrate(CALIB_SCENES[:1], NOISE_LEVELS[::4], ("wiener",))
        else:
            res["calibration"] = calibrate(CALIB_SCENES, NOISE_LEVELS,
                                           ("cho", "hyperlaplacian", "wiener"))
    if "iterations" in sections:
        print("iterations", flush=True)
        res["iterations"] = iterations()
    if "saturation" in sections:
        print("saturation", flush=True)
        res["saturation"] = saturation(RESULTS / f"{stem}_saturation.png")
    if "robustness" in sections:
        print("robustness", flush=True)
        res["robustness"] = robustness(RESULTS / f"{stem}_robustness.png")
    if "speed" in sections:
        print("speed", flush=True)
        res["speed"] = speed(3 if args.quick else 10, big=not args.quick)
    if partial and "reruns" in res:
        res["reruns"][-1]["wall_s"] = time.perf_counter() - t0
    else:
        res["meta"]["wall_s"] = time.perf_counter() - t0
    cmd = "python benchmarks/deconvolution.py" + (" --quick" if args.quick else "")
    (RESULTS / f"{stem}.json").write_text(json.dumps(res, indent=1, default=float))
    (RESULTS / f"{stem}.md").write_text(markdown(res, cmd))
    print(f"wrote {RESULTS / stem}.json/.md in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
