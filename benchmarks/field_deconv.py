"""Filter-flow Cho on kernel fields: the default iteration counts against `Cho.fast()`.

    python benchmarks/field_deconv.py --suite tuning      # decide here
    python benchmarks/field_deconv.py --suite held_out    # then check here, once

Each scene of `suites.ROTATION_SUITES` is simulated (`simulate_rotation`) and its kernel field
estimated (`deblur(..., DeblurConfig(motion="rotation"))`, the scene's intrinsics times
`1 + focal_error`). The field, and the true field on the same centres (the oracle), are then
deconvolved by `deconvolve_field` with `Cho()` (10 x 15 + 10 CG steps) and with `Cho.fast()`
(6 x 12 + 8): PSNR on the full grey frame, and steady-state time (fastest of `REPEATS` calls
after a compiling one) and the kernel field's own time (`deblur`'s kernel stages, a second
call), all in one run.

Writes `benchmarks/results/field_deconv_<suite>.json` and `.md`.
"""

import argparse
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402
import heldout  # noqa: E402
import suites  # noqa: E402
from rotation import true_field  # noqa: E402

import jaxdeblur as jd  # noqa: E402
from jaxdeblur._deconv._field import deconvolve_field  # noqa: E402
from jaxdeblur._simulate_rotation import simulate_rotation  # noqa: E402

REPEATS = 2
METHODS = {"default": jd.Cho(), "fast": jd.Cho.fast()}


def run_scene(scene: suites.RotationScene) -> dict:
    sim = simulate_rotation(heldout.source(scene.image), sensor_size=scene.sensor_size,
                            rotation_deg=scene.rotation_deg, path=scene.path, seed=scene.seed,
                            threshold_sigma=scene.threshold_sigma,
                            background_rate=scene.background_rate, frame_noise=scene.frame_noise)
    fx, fy, cx, cy = sim.intrinsics
    intrinsics = (fx * (1 + scene.focal_error), fy * (1 + scene.focal_error), cx, cy)
    config = jd.DeblurConfig(motion="rotation", intrinsics=intrinsics)
    for _ in range(2):  # the second call's stage times are steady state
        res = jd.deblur(sim.events, sim.blurred, sim.t_begin, sim.t_end, config=config)
    field = res.kernel_estimate.field
    truth = true_field(sim, field.centres)
    row = {"scene": scene.name, "sensor_size": list(scene.sensor_size), "grid": list(field.grid),
           "kernel_side": int(field.kernels.shape[-1]), "input_psnr": jd.psnr(sim.blurred, sim.sharp),
           "kernel_field_s": sum(v for k, v in res.timings.items() if k.startswith("kernel_"))}
    for fname, f in (("estimated", field), ("true", truth)):
        for mname, method in METHODS.items():
            deconvolve_field(sim.blurred, f, method=method)  # compiles
            img, seconds = _common.fastest(lambda: deconvolve_field(sim.blurred, f, method=method), REPEATS)
            row[f"{fname}_{mname}_psnr"] = jd.psnr(img, sim.sharp)
            row[f"{fname}_{mname}_s"] = seconds
    return row


def summary(rows: list[dict]) -> dict:
    out = {"scenes": len(rows)}
    for fname in ("estimated", "true"):
        d = np.array([r[f"{fname}_fast_psnr"] - r[f"{fname}_default_psnr"] for r in rows])
        t = np.array([r[f"{fname}_fast_s"] / r[f"{fname}_default_s"] for r in rows])
        out[fname] = {"fast_minus_default_db_mean": float(d.mean()), "fast_minus_default_db_worst": float(d.min()),
                      "time_ratio_median": float(np.median(t)),
                      "default_s_median": float(np.median([r[f"{fname}_default_s"] for r in rows])),
                      "fast_s_median": float(np.median([r[f"{fname}_fast_s"] for r in rows]))}
    out["kernel_field_s_median"] = float(np.median([r["kernel_field_s"] for r in rows]))
    return out


def markdown(suite: str, rows: list[dict], summ: dict) -> list[str]:
    lines = [f"# Filter-flow Cho: `Cho()` against `Cho.fast()` on kernel fields ({suite} suite)",
             "PSNR on the full grey frame; steady-state seconds of `deconvolve_field` (fastest of "
             f"{REPEATS} after a compiling call); kernel field: `deblur`'s kernel stages, steady state.", ""]
    for fname in ("estimated", "true"):
        s = summ[fname]
        lines.append(f"- {fname} field: fast minus default {s['fast_minus_default_db_mean']:+.2f} dB mean "
                     f"(worst {s['fast_minus_default_db_worst']:+.2f}); time {s['fast_s_median']:.2f} s against "
                     f"{s['default_s_median']:.2f} s median (ratio {s['time_ratio_median']:.2f}).")
    lines += [f"- the kernel field itself: {summ['kernel_field_s_median']:.2f} s median.", "",
              "| scene | grid | kernel | input dB | estimated field: default dB / s | fast dB / s | true field: default | fast |",
              "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['scene']} | {r['grid'][0]}x{r['grid'][1]} | {r['kernel_side']} | {r['input_psnr']:.2f} | "
            f"{r['estimated_default_psnr']:.2f} / {r['estimated_default_s']:.2f} | "
            f"{r['estimated_fast_psnr']:.2f} / {r['estimated_fast_s']:.2f} | "
            f"{r['true_default_psnr']:.2f} / {r['true_default_s']:.2f} | {r['true_fast_psnr']:.2f} / {r['true_fast_s']:.2f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", choices=sorted(suites.ROTATION_SUITES), default="tuning")
    ap.add_argument("--scene", action="append", default=[], help="only these scenes (by name)")
    args = ap.parse_args()
    rec = _common.record()
    chosen = [s for s in suites.ROTATION_SUITES[args.suite] if not args.scene or s.name in args.scene]
    start = time.perf_counter()
    rows = []
    for scene in chosen:
        row = run_scene(scene)
        rows.append(row)
        print(f"{row['scene']:28s} grid {row['grid']} k {row['kernel_side']}  estimated: "
              f"{row['estimated_default_psnr']:.2f} dB {row['estimated_default_s']:.2f} s -> fast "
              f"{row['estimated_fast_psnr']:.2f} dB {row['estimated_fast_s']:.2f} s  true: "
              f"{row['true_default_psnr']:.2f} -> {row['true_fast_psnr']:.2f}", flush=True)
    summ = summary(rows)
    stem = f"field_deconv_{args.suite}" + ("_partial" if args.scene else "")
    paths = _common.write_results(stem, {"suite": args.suite, "summary": summ, "scenes": rows},
                                  markdown(args.suite, rows, summ), rec, time.perf_counter() - start)
    print(summ)
    print("wrote", *paths)


if __name__ == "__main__":
    main()
