"""Rotational camera shake: the kernel field against one uniform kernel, and `auto`'s choice.

Each scene of `suites.ROTATION_SUITES` is simulated with `simulate_rotation` (a camera turning
about its optical centre; exact ground truth) and restored five ways, all with Cho:

- `uniform`: today's default (`DeblurConfig()`: translation, one kernel);
- `field`: `motion="rotation"` (per-window rotation, a kernel field, patch-wise deconvolution),
  given the scene's intrinsics (times `1 + focal_error`);
- `auto`: `motion="auto"` (the same intrinsics);
- `true field`: the true kernel field on the same grid, patch-wise (the oracle of `field`);
- `true centre`: the true kernel at the frame centre, one kernel for the whole frame.

The uniform scenes of `suites.ROTATION_UNIFORM` (translating cameras from `benchmarks/heldout.py`)
check that `auto` keeps them on the translation route, unchanged. PSNR on the full grey frame.

    python benchmarks/rotation.py --suite tuning|held_out [--scene NAME ...]
"""

import argparse
import dataclasses
import time

import numpy as np

import _common
import heldout
import suites

import jaxdeblur as jd
from jaxdeblur._deconv._field import deconvolve_field
from jaxdeblur._field import KernelField, pad_kernels, region_centres
from jaxdeblur._simulate_rotation import simulate_rotation


def true_field(sim, centres: np.ndarray) -> KernelField:
    """The simulation's exact kernels at region `centres` `[gy, gx, 2]`."""
    ks = pad_kernels([sim.kernel_at(c) for c in centres.reshape(-1, 2)])
    return KernelField(ks.reshape(*centres.shape[:2], *ks.shape[1:]), centres,
                       tuple(sim.params["sensor_size"]), model="true")


def run_rotation(scene: suites.RotationScene, figure=None, trajectory: str = "paper") -> dict:
    """One scene's row; with `figure` (a path), also its side-by-side figure. `trajectory`:
    the field's route (`"joint"`: one spline of the rotation fitted to all the events; `auto`
    is then not run)."""
    start = time.perf_counter()
    sim = simulate_rotation(heldout.source(scene.image), sensor_size=scene.sensor_size,
                            rotation_deg=scene.rotation_deg, path=scene.path, seed=scene.seed,
                            threshold_sigma=scene.threshold_sigma,
                            background_rate=scene.background_rate, frame_noise=scene.frame_noise)
    t_sim = time.perf_counter() - start
    fx, fy, cx, cy = sim.intrinsics
    intrinsics = (fx * (1 + scene.focal_error), fy * (1 + scene.focal_error), cx, cy)
    row = {"scene": scene.name, "sensor_size": list(scene.sensor_size),
           "rotation_deg": list(scene.rotation_deg), "focal_error": scene.focal_error,
           "events": int(len(sim.events.time_slice(sim.t_begin, sim.t_end))),
           "input_psnr": jd.psnr(sim.blurred, sim.sharp), "simulate_s": t_sim}
    centre = sim.kernel_at((cx, cy))
    row["true_centre_psnr"] = jd.psnr(np.asarray(jd.deconvolve(sim.blurred, centre)), sim.sharp)
    truth = None
    images = {}
    routes = (("field", "rotation"), ("uniform", "translation")) + (
        (("auto", "auto"),) if trajectory == "paper" else ())
    for name, motion in routes:
        kernel = jd.KernelConfig(trajectory=trajectory if name == "field" else "paper")
        config = jd.DeblurConfig(kernel=kernel, motion=motion, intrinsics=intrinsics)
        t0 = time.perf_counter()
        res = jd.deblur(sim.events, sim.blurred, sim.t_begin, sim.t_end, config=config)
        row[f"{name}_s"] = time.perf_counter() - t0
        row[f"{name}_psnr"] = jd.psnr(res.image, sim.sharp)
        images[name] = res
        est = res.kernel_estimate
        if truth is None:  # the oracle: the exact kernels at the estimated field's centres
            truth = true_field(sim, est.field.centres if est.field is not None
                               else region_centres(scene.sensor_size, jd.KernelConfig().field_grid))
            row["field_grid"] = list(truth.grid)
            row["true_field_psnr"] = jd.psnr(deconvolve_field(sim.blurred, truth), sim.sharp)
        if est.field is not None and est.field.grid == truth.grid:
            row[f"{name}_ncc"] = float(np.median(
                [jd.kernel_ncc(k, t) for k, t in zip(est.field.kernels.reshape(-1, *est.field.kernels.shape[2:]),
                                                     truth.kernels.reshape(-1, *truth.kernels.shape[2:]))]))
            row[f"{name}_spread_px"] = est.field.spread()
        if res.selection is not None:
            row["auto_choice"] = res.selection.chosen
            row["auto_contrast_ratio"] = res.selection.contrast_ratio
        if name == "field" and est.joint is not None:
            j = est.joint
            row["joint"] = {"n_control": j.n_control, "limited_by": j.reason["limited_by"], "kept": j.kept,
                            "contrast_start": j.contrast_start, "contrast_fit": j.contrast_fit, "steps": j.steps}
    if figure is not None:
        from jaxdeblur.figures import field_comparison_figure

        field_comparison_figure(figure, [
            (f"blurred {row['input_psnr']:.2f} dB", sim.blurred),
            (f"one kernel (translation, default) {row['uniform_psnr']:.2f} dB", images["uniform"].image),
            (f"kernel field (--motion rotation) {row['field_psnr']:.2f} dB", images["field"].image),
            ("sharp (truth)", sim.sharp)], images["field"].kernel_estimate.field)
    row["field_gap_db"] = row["field_psnr"] - row["true_field_psnr"]
    row["field_over_uniform_db"] = row["field_psnr"] - row["uniform_psnr"]
    return row


def run_uniform(name: str) -> dict:
    """A translating scene of `benchmarks/heldout.py`: `auto` against the default."""
    scene = next(s for s in suites.TUNING + suites.HELD_OUT if s.name == name)
    sim, events = heldout.build(scene)
    sharp, blurred = heldout.grey(sim.sharp), heldout.grey(sim.blurred)
    row = {"scene": name}
    for label, motion in (("uniform", "translation"), ("auto", "auto")):
        res = jd.deblur(events, blurred, sim.t_begin, sim.t_end, config=jd.DeblurConfig(motion=motion))
        row[f"{label}_psnr"] = jd.psnr(res.image, sharp)
        if res.selection is not None:
            row["auto_choice"] = res.selection.chosen
            row["auto_contrast_ratio"] = res.selection.contrast_ratio
            row["auto_spread_px"] = res.selection.field_spread
    row["auto_minus_uniform_db"] = row["auto_psnr"] - row["uniform_psnr"]
    return row


def markdown(suite: str, rows: list[dict], uniform: list[dict], trajectory: str = "paper") -> list[str]:
    gap = np.array([r["field_gap_db"] for r in rows])
    over = np.array([r["field_over_uniform_db"] for r in rows])
    route = "" if trajectory == "paper" else f" --trajectory {trajectory}"
    lines = [
        f"# Rotational shake ({suite.replace('_', '-')} suite): kernel field against one kernel"
        + (f" (field on the {trajectory} route)" if route else ""),
        "",
        "Scenes: `benchmarks/suites.py` (`ROTATION_" + suite.upper() + "`), `simulate_rotation`; "
        "Cho throughout; PSNR dB, "
        "full grey frame. uniform = today's default (translation, one kernel); field = "
        f"`--motion rotation{route}` (grid refined from " + "x".join(map(str, jd.KernelConfig().field_grid))
        + " as the field needs: the grid column); auto = `--motion auto`; true field / true centre "
        "= the exact kernels at the field's centres / the exact centre kernel for the whole frame.",
        "",
        f"Field minus true field: median {np.median(gap):+.2f} dB, worst {gap.min():+.2f} dB; "
        f"field minus uniform: median {np.median(over):+.2f} dB, least {over.min():+.2f} dB.",
        "",
        "| scene | sensor | events | input | uniform | field | grid | auto (choice) | true field | true centre | field NCC | field - true field |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['scene']} | {r['sensor_size'][0]}x{r['sensor_size'][1]} | {r['events']:,} | "
            f"{r['input_psnr']:.2f} | {r['uniform_psnr']:.2f} | {r['field_psnr']:.2f} | "
            f"{r['field_grid'][0]}x{r['field_grid'][1]} | "
            + (f"{r['auto_psnr']:.2f} ({r['auto_choice']}) | " if "auto_psnr" in r else "not run | ")
            + f"{r['true_field_psnr']:.2f} | "
            f"{r['true_centre_psnr']:.2f} | {r.get('field_ncc', float('nan')):.3f} | {r['field_gap_db']:+.2f} |")
    if uniform:
        lines += ["", "Translating scenes (`benchmarks/heldout.py`): `auto` against the default.", "",
                  "| scene | uniform | auto (choice) | auto - uniform |", "|---|---|---|---|"]
        for r in uniform:
            lines.append(f"| {r['scene']} | {r['uniform_psnr']:.2f} | {r['auto_psnr']:.2f} "
                         f"({r['auto_choice']}) | {r['auto_minus_uniform_db']:+.2f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", choices=sorted(suites.ROTATION_SUITES), default="held_out")
    ap.add_argument("--scene", action="append", default=[], help="only these scenes (by name)")
    ap.add_argument("--figure", metavar="PNG", help="the side-by-side figure of --figure-scene")
    ap.add_argument("--figure-scene", default="astronaut/linear", help="(default astronaut/linear)")
    ap.add_argument("--trajectory", choices=("paper", "joint"), default="paper",
                    help="the field's route (joint: auto and the translating scenes are not run)")
    args = ap.parse_args()
    rec = _common.record()
    chosen = suites.ROTATION_SUITES[args.suite]
    uniform_names = suites.ROTATION_UNIFORM[args.suite] if args.trajectory == "paper" else ()
    if args.scene:
        chosen = tuple(s for s in chosen if s.name in args.scene)
        uniform_names = tuple(n for n in uniform_names if n in args.scene)
    start = time.perf_counter()
    rows, uniform = [], []
    for scene in chosen:
        row = run_rotation(scene, args.figure if scene.name == args.figure_scene else None, args.trajectory)
        rows.append(row)
        print(f"{row['scene']:28s} {row['events']:>9,} ev  input {row['input_psnr']:5.2f}  uniform "
              f"{row['uniform_psnr']:5.2f}  field {row['field_psnr']:5.2f}  "
              + (f"auto {row['auto_psnr']:5.2f} ({row['auto_choice']})  " if "auto_psnr" in row else "")
              + f"true field {row['true_field_psnr']:5.2f}  true centre "
              f"{row['true_centre_psnr']:5.2f}  NCC {row.get('field_ncc', float('nan')):.3f}"
              + (f"  joint K {row['joint']['n_control']} kept {row['joint']['kept']}" if "joint" in row else ""),
              flush=True)
    for name in uniform_names:
        row = run_uniform(name)
        uniform.append(row)
        print(f"{name:28s} uniform {row['uniform_psnr']:5.2f}  auto {row['auto_psnr']:5.2f} "
              f"({row['auto_choice']}, ratio {row['auto_contrast_ratio']:.4f}, spread {row['auto_spread_px']:.2f} px)",
              flush=True)
    stem = (f"rotation_{args.suite}" + ("" if args.trajectory == "paper" else f"_{args.trajectory}")
            + ("_partial" if args.scene else ""))
    data = {"suite": args.suite, "scenes": rows, "uniform": uniform,
            "scene_specs": [dataclasses.asdict(s) for s in chosen]}
    paths = _common.write_results(stem, data, markdown(args.suite, rows, uniform, args.trajectory), rec,
                                  time.perf_counter() - start)
    print("wrote", *paths)


if __name__ == "__main__":
    main()
