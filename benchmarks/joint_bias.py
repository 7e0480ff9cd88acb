"""The joint trajectory fit's bias and the evidence for its acceptance gate, on the tuning suite.

    python benchmarks/joint_bias.py            # the 27 tuning scenes
    python benchmarks/joint_bias.py --quick    # 3 of them

Per scene (`benchmarks/suites.py`, `TUNING`; never the held-out suite, on which nothing is
chosen):

- **Bias**: `refine_spline` started from the TRUE trajectory (`fit_spline` of the simulator's
  displacement, the control-point count the estimator chose), with the events at their raw
  times and at their step-centre times (`_joint.step_centre_times`, what the joint route uses).
  An unbiased objective leaves the truth where it is: reported are the fit's contrast gain over
  the truth and its distance from it (px rms over the exposure).
- **Basin**: `refine_spline` started from the truth plus random control-point offsets (seeded
  per scene, scaled to `PERTURBATIONS` px rms of path over the exposure): the distance from the
  truth where it ends.
- **Gate**: the joint route with every fit kept (`JOINT_MIN_GAIN` set to -1 in this process):
  ours minus the oracle (the same Cho deconvolution with the true kernel), dB, for the
  per-window start and for the fit, and the fit's contrast gain over the start, the quantity
  `JOINT_MIN_GAIN` thresholds.

Writes `benchmarks/results/joint_bias[_quick].json` and `.md`.
"""

import argparse
import pathlib
import sys
import time

import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402
import heldout  # noqa: E402
import suites  # noqa: E402

import jaxdeblur as jd  # noqa: E402
from jaxdeblur import _joint  # noqa: E402
from jaxdeblur._kernel import rasterise_kernel  # noqa: E402

QUICK = ("camera/circle", "brick/circle", "brick/shake")
PERTURBATIONS = (2.0, 4.0, 8.0)  # px rms of the basin's starts


def run_scene(scene: suites.Scene) -> dict:
    sim, events = heldout.build(scene)
    T = sim.t_end - sim.t_begin
    saved = _joint.JOINT_MIN_GAIN
    _joint.JOINT_MIN_GAIN = -1.0  # keep every fit
    try:
        est = jd.estimate_kernel(events, sim.t_begin, sim.t_end,
                                 config=jd.KernelConfig(trajectory="joint"))
    finally:
        _joint.JOINT_MIN_GAIN = saved
    fit = est.joint
    sharp, blurred = heldout.grey(sim.sharp), heldout.grey(sim.blurred)

    def psnr(kernel):
        return jd.psnr(sharp, np.asarray(jd.deconvolve(blurred, kernel, method="cho")))

    oracle = psnr(sim.kernel)
    row = {"scene": scene.name, "n_control": fit.n_control,
           "start_gap_db": psnr(fit.start_kernel) - oracle, "fit_gap_db": psnr(est.kernel) - oracle,
           "fit_gain_over_start": fit.contrast_fit / fit.contrast_start - 1.0}

    t = np.linspace(sim.t_begin, sim.t_end, 2049)
    truth = sim.displacement(t) - sim.displacement(np.array([0.5 * (sim.t_begin + sim.t_end)]))
    c_true = _joint.fit_spline(t, truth, fit.n_control, sim.t_begin, sim.t_end)
    canvas = _joint.joint_canvas(events.sensor_size, float(np.max(np.abs(truth))))
    for name, gap in (("raw", 0.0), ("step_centre", _joint.STEP_GAP)):
        ev = _joint.joint_events(events, sim.t_begin, sim.t_end, seed=0, step_gap=gap)
        c, f_true, f_fit, _ = _joint.refine_spline_jit(jnp.asarray(c_true, jnp.float32), ev, canvas,
                                                       fov_taper=8.0, objective="variance")
        d = _joint.spline_positions(np.asarray(c, np.float64), (t - sim.t_begin) / T)
        row[f"{name}_gain_over_truth"] = float(f_fit) / float(f_true) - 1.0
        row[f"{name}_rms_px"] = float(np.sqrt(np.mean(np.sum((d - truth) ** 2, axis=1))))
        row[f"{name}_gap_db"] = psnr(rasterise_kernel(d)) - oracle
    rng = np.random.default_rng(scene.seed)
    for amp in PERTURBATIONS:
        offsets = rng.normal(size=c_true.shape)
        d0 = _joint.spline_positions(c_true + offsets, (t - sim.t_begin) / T)
        c0 = c_true + offsets * amp / np.sqrt(np.mean(np.sum((d0 - truth) ** 2, axis=1)))
        wide = _joint.joint_canvas(events.sensor_size, float(np.max(np.abs(truth))) + 2 * amp)
        c = _joint.refine_spline_jit(jnp.asarray(c0, jnp.float32), ev, wide, fov_taper=8.0,
                                     objective="variance")[0]
        d = _joint.spline_positions(np.asarray(c, np.float64), (t - sim.t_begin) / T)
        row[f"basin_{amp:g}px_rms_px"] = float(np.sqrt(np.mean(np.sum((d - truth) ** 2, axis=1))))
    return row


def markdown(rows: list[dict]) -> list[str]:
    wins = [r for r in rows if r["fit_gap_db"] > r["start_gap_db"]]
    gains = np.array([r["fit_gain_over_start"] for r in rows])
    lines = [
        "# Joint trajectory fit: bias from the truth, and the acceptance gate's evidence (tuning suite)",
        "From the truth: `refine_spline` started on the true trajectory, events at raw and at "
        "step-centre times (what the joint route uses); gain = contrast over the truth's, rms = "
        "distance from the truth over the exposure. From the start: the joint route with every "
        "fit kept; gap = ours minus the oracle (same Cho, true kernel), dB; gain = the fit's "
        "contrast over the per-window start's (what `JOINT_MIN_GAIN` thresholds).",
        "",
        f"Fit from the start better than the start on {len(wins)} of {len(rows)} scenes; its "
        f"gain over the start {100 * gains.min():.2f} to {100 * gains.max():.2f} %. From the "
        "truth, median gain over the truth "
        f"{100 * np.median([r['raw_gain_over_truth'] for r in rows]):.2f} % (raw times) and "
        f"{100 * np.median([r['step_centre_gain_over_truth'] for r in rows]):.2f} % (step-centre), "
        f"median distance {np.median([r['raw_rms_px'] for r in rows]):.3f} and "
        f"{np.median([r['step_centre_rms_px'] for r in rows]):.3f} px rms.",
        "",
        "Basin (from the truth plus random control-point offsets): "
        + "; ".join(
            f"{amp:g} px rms off, end distance median "
            f"{np.median([r[f'basin_{amp:g}px_rms_px'] for r in rows]):.3f} px, below 0.5 px on "
            f"{sum(r[f'basin_{amp:g}px_rms_px'] < 0.5 for r in rows)} of {len(rows)}, worst "
            f"{max(r[f'basin_{amp:g}px_rms_px'] for r in rows):.2f}" for amp in PERTURBATIONS) + ".",
        "",
        "| scene | K | from truth, raw: gain / rms px / gap dB | from truth, step-centre: gain / rms px / gap dB "
        "| basin: end rms px from " + " / ".join(f"{a:g}" for a in PERTURBATIONS) + " px "
        "| from start: start gap dB | fit gap dB | fit gain |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['scene']} | {r['n_control']} | {100 * r['raw_gain_over_truth']:+.2f} % / "
            f"{r['raw_rms_px']:.3f} / {r['raw_gap_db']:+.2f} | "
            f"{100 * r['step_centre_gain_over_truth']:+.2f} % / {r['step_centre_rms_px']:.3f} / "
            f"{r['step_centre_gap_db']:+.2f} | "
            + " / ".join(f"{r[f'basin_{a:g}px_rms_px']:.2f}" for a in PERTURBATIONS)
            + f" | {r['start_gap_db']:+.2f} | {r['fit_gap_db']:+.2f} | "
            f"{100 * r['fit_gain_over_start']:.2f} % |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help=f"only {', '.join(QUICK)}")
    args = ap.parse_args()
    suites._check()
    rec = _common.record()
    chosen = [s for s in suites.TUNING if not args.quick or s.name in QUICK]
    start = time.perf_counter()
    rows = []
    for scene in chosen:
        rows.append(run_scene(scene))
        r = rows[-1]
        print(f"{r['scene']:20s} K {r['n_control']:2d}  truth raw {100 * r['raw_gain_over_truth']:+.2f} % "
              f"{r['raw_rms_px']:.3f} px  step-centre {100 * r['step_centre_gain_over_truth']:+.2f} % "
              f"{r['step_centre_rms_px']:.3f} px  start {r['start_gap_db']:+.2f}  fit {r['fit_gap_db']:+.2f} dB "
              f"gain {100 * r['fit_gain_over_start']:.2f} %", flush=True)
    paths = _common.write_results("joint_bias" + ("_quick" if args.quick else ""), {"scenes": rows},
                                  markdown(rows), rec, time.perf_counter() - start)
    print("wrote", *paths)


if __name__ == "__main__":
    main()
