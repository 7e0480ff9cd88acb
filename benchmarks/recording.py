"""Frames per second of `deblur_recording` on one CPU device: one frame at a time against two in
flight (`overlap`), on the same recording in the same process.

    python benchmarks/recording.py            # 12 frames, 3 repeats
    python benchmarks/recording.py --quick    # 6 frames, 2 repeats

The recording: `simulate_sequence` (camera, circle, 346x260, 30 px of blur per 40 ms exposure,
frames 50 ms apart), its events thinned (seeded, uniformly) to about 100 k per exposure, written
as HDF5 (`write_recording`). Accuracy first: the PSNR of each restored frame against its sharp
truth, and whether both modes write the same frames (byte for byte) and report. Then the wall
time of whole `deblur_recording` calls (pre-scan, reading, estimation, deconvolution, writing;
Cho defaults, no fusion) after one warm-up call that compiles, the two modes alternating, median
of the repeats; and the mean per-frame stage times the report gives (which overlap inflates:
two frames share the cores).

Writes `benchmarks/results/recording.json` and `recording.md` (`recording_quick.*` with --quick).
"""

import argparse
import pathlib
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402

import jaxdeblur as jd  # noqa: E402
from jaxdeblur.io import read_image  # noqa: E402

SENSOR = (346, 260)
EVENTS_PER_EXPOSURE = 100_000


def make_recording(path: pathlib.Path, n_frames: int) -> tuple[jd.SimulatedSequence, jd.Events]:
    seq = jd.simulate_sequence("camera", "circle", n_frames=n_frames, sensor_size=SENSOR, blur_length=30.0,
                               t_begin=0.1, seed=0)
    ev = seq.events
    in_exposures = sum(int(np.count_nonzero((ev.t >= f.t_begin) & (ev.t < f.t_end))) for f in seq.frames)
    n_keep = min(len(ev), int(len(ev) * EVENTS_PER_EXPOSURE * n_frames / in_exposures))
    keep = np.sort(np.random.default_rng(0).choice(len(ev), size=n_keep, replace=False))
    events = jd.Events(ev.x[keep], ev.y[keep], ev.t[keep], ev.p[keep], ev.sensor_size)
    jd.write_recording(path, events, np.stack([f.blurred for f in seq.frames]),
                       [f.t_begin for f in seq.frames], [f.t_end for f in seq.frames])
    return seq, events


def run(path, out, overlap: bool) -> tuple[float, list[dict]]:
    start = time.perf_counter()
    entries = jd.deblur_recording(path, out, progress=False, overlap=overlap)
    return time.perf_counter() - start, entries


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="6 frames, 2 repeats")
    args = ap.parse_args()
    n_frames, repeats = (6, 2) if args.quick else (12, 3)
    rec = _common.record()
    wall_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        path = tmp / "recording.h5"
        seq, written = make_recording(path, n_frames)
        events = [int(np.count_nonzero((written.t >= f.t_begin) & (written.t < f.t_end))) for f in seq.frames]
        compile_s, _ = run(path, tmp / "warm", False)
        walls = {False: [], True: []}
        entries = {}
        for i in range(repeats):
            for overlap in (False, True):
                wall, entries[overlap] = run(path, tmp / f"out_{overlap}_{i}", overlap)
                walls[overlap].append(wall)
                print(f"overlap={overlap} repeat {i}: {wall:.2f} s, {n_frames / wall:.2f} frames/s", flush=True)
        last = repeats - 1
        same_frames = all((tmp / f"out_False_{last}" / e["output"]).read_bytes()
                          == (tmp / f"out_True_{last}" / e["output"]).read_bytes() for e in entries[False])
        strip = [[{k: v for k, v in e.items() if k != "timings_s"} for e in entries[o]] for o in (False, True)]
        psnr_out = [jd.psnr(f.sharp, read_image(tmp / f"out_True_{last}" / e["output"])[0])
                    for f, e in zip(seq.frames, entries[True])]
        psnr_in = [jd.psnr(f.sharp, f.blurred) for f in seq.frames]

    def stage_means(es):
        keys = es[0]["timings_s"].keys()
        return {k: float(np.mean([e["timings_s"][k] for e in es])) for k in keys}

    res = {
        "frames": n_frames, "events_per_exposure_mean": float(np.mean(events)), "repeats": repeats,
        "first_call_s": compile_s, "identical_frames": bool(same_frames), "identical_reports": strip[0] == strip[1],
        "psnr_in_mean": float(np.mean(psnr_in)), "psnr_out_mean": float(np.mean(psnr_out)),
        "psnr_out_min_gain": float(np.min(np.subtract(psnr_out, psnr_in))),
        "modes": {name: {"wall_s": walls[o], "wall_s_median": float(np.median(walls[o])),
                         "frames_per_s": n_frames / float(np.median(walls[o])), "stage_mean_s": stage_means(entries[o])}
                  for name, o in (("one at a time", False), ("two in flight", True))},
    }
    res["speedup"] = res["modes"]["one at a time"]["wall_s_median"] / res["modes"]["two in flight"]["wall_s_median"]
    lines = [
        "# Recording throughput: one frame at a time against two in flight",
        f"`deblur_recording` on one CPU device: {n_frames} simulated 346x260 frames (camera, circle, 30 px), "
        f"{res['events_per_exposure_mean']:,.0f} events per exposure on average, Cho defaults, no fusion. "
        f"Whole calls (pre-scan, reading, estimation, deconvolution, writing) after a warm-up call "
        f"({compile_s:.1f} s, compiling); the modes alternate, median of {repeats}.",
        "",
        f"Accuracy: mean PSNR {res['psnr_in_mean']:.2f} dB in, {res['psnr_out_mean']:.2f} dB out (smallest gain "
        f"{res['psnr_out_min_gain']:+.2f} dB); frames identical byte for byte between the modes: "
        f"{res['identical_frames']}; reports identical (timings aside): {res['identical_reports']}.",
        "",
        "| mode | wall s (median) | frames/s | kernel solve s/frame | deconvolve s/frame |",
        "|---|---|---|---|---|",
    ]
    for name, m in res["modes"].items():
        st = m["stage_mean_s"]
        lines.append(f"| {name} | {m['wall_s_median']:.2f} | {m['frames_per_s']:.2f} | {st.get('kernel_solve', float('nan')):.3f} | "
                     f"{st.get('deconvolve', float('nan')):.3f} |")
    lines += ["", f"Two in flight: {res['speedup']:.2f}x the frames/s of one at a time (one run, same inputs)."]
    paths = _common.write_results("recording" + ("_quick" if args.quick else ""), res, lines, rec,
                                  time.perf_counter() - wall_start)
    print("wrote", *paths)


if __name__ == "__main__":
    main()
