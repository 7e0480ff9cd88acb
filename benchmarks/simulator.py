"""Simulator throughput: ~500 sub-frames at 320x240 producing ~2 M events.

    python benchmarks/simulator.py [--repeats 5]

Checks accuracy first (blur model PSNR against scipy's convolve2d, ESIM's per-pixel invariant),
then times `simulate` end to end (median and spread over repeats) with its per-stage timings,
and writes benchmarks/results/simulator.{json,md}.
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
import scipy.signal

import jaxdeblur
from jaxdeblur import _simulate as sm

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402  (benchmarks/: the record every results file carries)

CONFIG = dict(
    image="brick",  # textured scikit-image sample
    pattern="circle",
    sensor_size=(320, 240),
    blur_length=83.0,  # 0.25 px sub-frame step -> 334 sub-frames in the exposure, 503 in all
    contrast_threshold=0.12,
    seed=0,
)
RESULTS = pathlib.Path(__file__).resolve().parent / "results"


def _accuracy(sim) -> dict:
    k = sim.kernel
    r = k.shape[0] // 2
    pred = scipy.signal.convolve2d(sim.sharp.astype(np.float64), k.astype(np.float64), "same")
    err = (pred - sim.blurred)[r:-r, r:-r]
    psnr = float(10 * np.log10(1.0 / np.mean(err**2)))
    ev = sim.events
    w, h = ev.sensor_size
    c_pos, c_neg = sim.params["contrast_threshold"]
    net = np.zeros((h, w))
    np.add.at(net, (ev.y, ev.x), np.where(ev.p > 0, c_pos, -c_neg))
    log0 = np.log(sim.frame_at(sim.params["t_sim_begin"]).astype(np.float64) + sm.LOG_EPS)
    log1 = np.log(sim.frame_at(sim.params["t_sim_end"]).astype(np.float64) + sm.LOG_EPS)
    res = log1 - log0 - net
    invariant = bool(np.all(res > -c_neg - 1e-5) and np.all(res < c_pos + 1e-5))
    return {"blur_model_psnr_db": psnr, "esim_invariant_holds": invariant}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    _common.record_on_exit()  # the command, commit, tree, versions and load in every results file
    cfg = dict(CONFIG)
    image, pattern = cfg.pop("image"), cfg.pop("pattern")

    # Warm-up (imports, the sample image's first load) and the accuracy check.
    sim = jaxdeblur.simulate(image, pattern, **cfg)
    acc = _accuracy(sim)
    if acc["blur_model_psnr_db"] < 50 or not acc["esim_invariant_holds"]:
        print("ACCURACY CHECK FAILED:", acc, file=sys.stderr)

    walls, stages = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        s = jaxdeblur.simulate(image, pattern, **cfg)
        walls.append(time.perf_counter() - t0)
        stages.append(s.timings)
        assert len(s.events) == len(sim.events)  # deterministic
    n_ev = len(sim.events)
    med = float(np.median(walls))
    stage_med = {k: float(np.median([st[k] for st in stages])) for k in stages[0]}

    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True,
            cwd=pathlib.Path(__file__).parent,
        ).stdout.strip()
    except Exception:  # pragma: no cover
        commit = "unknown"
    result = {
        "command": "python benchmarks/simulator.py --repeats %d" % args.repeats,
        "config": {"image": image, "pattern": pattern, **{k: list(v) if isinstance(v, tuple) else v for k, v in cfg.items()}},
        "n_subframes": sim.params["n_subframes"],
        "n_events": n_ev,
        "accuracy": acc,
        "wall_s": {"median": med, "min": float(np.min(walls)), "max": float(np.max(walls)), "all": walls},
        "stage_median_s": stage_med,
        "events_per_s": n_ev / med,
        "events_per_s_esim_stage": n_ev / stage_med["events"],
        "meta": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "cpu": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "commit": commit,
            "note": "2-core machine shared with 3 other processes working at the same time: timings are noisy",
        },
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "simulator.json").write_text(json.dumps(result, indent=2) + "\n")
    rows = "\n".join(f"| {k} | {v * 1e3:.0f} |" for k, v in stage_med.items())
    md = f"""# Simulator throughput

Command: `{result["command"]}` (commit {commit}).

{image}, {pattern}, {cfg["sensor_size"][0]}x{cfg["sensor_size"][1]}, {sim.params["n_subframes"]} sub-frames
(0.25 px steps, blur length {cfg["blur_length"]} px, margins 0.25), C = {cfg["contrast_threshold"]}:
**{n_ev:,} events in {med:.2f} s** median of {args.repeats} (min {min(walls):.2f}, max {max(walls):.2f}),
{n_ev / med / 1e6:.2f} M events/s end to end. Target: at most 10 s on 2 cores.

Accuracy checked first: blur model `convolve2d(sharp, kernel) vs blurred` {acc["blur_model_psnr_db"]:.0f} dB,
ESIM per-pixel invariant (net event contrast within one threshold of the log change):
{"holds" if acc["esim_invariant_holds"] else "FAILS"}.

| stage | median ms |
|---|---|
{rows}

The machine has {os.cpu_count()} cores and was shared with 3 other helpers working at the same time;
timings are noisy. numpy {np.__version__}, Python {platform.python_version()}; single-threaded numpy code.
"""
    (RESULTS / "simulator.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
