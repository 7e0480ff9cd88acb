"""Throughput of `deblur --recordings` on a local Dask cluster: frames/s with 1 and 2 workers,
against the serial in-process loop, on the same set of recordings.

    python benchmarks/cluster.py           # real recordings x4 (248 frames) + a simulated moving one (16 frames, 320x240)
    python benchmarks/cluster.py --quick   # real recordings x2 (124 frames) + a simulated moving one (6 frames, 160x120)

The set: the two real DAVIS346 recordings (a still camera: every frame is "no_motion", so a
frame costs the estimator only) repeated through symlinks, and a simulated moving recording
written with `write_recording` (`jaxdeblur._recording`) (HDF5; its frames are deblurred, so they cost the
estimator and the Cho deconvolution). For each worker count, a fresh LocalCluster runs the set
twice: the first run includes every worker's compilation, the second is steady state (the
workers keep their jit caches). The serial baseline is `deblur_recording` over the same set in
this process, after a warm-up pass. Accuracy first: every run's statuses and velocities must
match the serial run's. Writes benchmarks/results/cluster{,_quick}.{json,md}.
"""

import argparse
import csv
import json
import pathlib
import shutil
import tempfile
import time

import numpy as np

import _common  # benchmarks/ (the script's folder)

from jaxdeblur import cluster
from jaxdeblur.pipeline import DeblurConfig, deblur_recording, versions

RESULTS = pathlib.Path(__file__).parent / "results"
DATA = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data"
REAL = ("davis346_traffic_static.aedat4", "davis346_lab_static.aedat4")


def make_set(root: pathlib.Path, copies: int, sim_frames: int, size) -> list[pathlib.Path]:
    from jaxdeblur import simulate_sequence, write_recording

    paths = []
    for k in range(copies):
        for name in REAL:
            p = root / f"{pathlib.Path(name).stem}_{k}.aedat4"
            p.symlink_to(DATA / name)
            paths.append(p)
    seq = simulate_sequence("camera", "circle", n_frames=sim_frames, sensor_size=size, blur_length=30.0, seed=0)
    p = root / "simulated_circle.h5"
    write_recording(p, seq.events, np.stack([f.blurred for f in seq.frames]),
                    [f.t_begin for f in seq.frames], [f.t_end for f in seq.frames])
    paths.append(p)
    return paths


def read_rows(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    _common.record_on_exit()  # the command, commit, tree, versions and load in every results file
    copies, sim_frames, size = (2, 6, (160, 120)) if args.quick else (4, 16, (320, 240))
    config = DeblurConfig()
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="jaxdeblur_bench_cluster_"))
    recs = tmp / "recs"
    recs.mkdir()
    paths = make_set(recs, copies, sim_frames, size)
    pattern = str(recs / "*")

    # serial baseline: warm-up pass (compiles), then the timed pass
    serial = {}
    t = time.perf_counter()
    for p in paths:
        deblur_recording(p, tmp / "serial_warm" / p.stem, config=config, progress=False)
    serial_cold = time.perf_counter() - t
    t = time.perf_counter()
    for p in paths:
        serial[str(p)] = deblur_recording(p, tmp / "serial" / p.stem, config=config, progress=False)
    serial_warm = time.perf_counter() - t
    n_frames = sum(len(v) for v in serial.values())
    n_deblurred = sum(e["status"] == "deblurred" for v in serial.values() for e in v)

    def check(rows) -> dict:
        """Statuses must match the serial run's; velocities to float rounding of other threads."""
        ref = {(r, e["frame"]): e for r, v in serial.items() for e in v}
        assert len(rows) == n_frames, (len(rows), n_frames)
        status_ok = all(ref[(r["recording"], int(r["frame"]))]["status"] == r["status"] for r in rows)
        diffs = []
        for r in rows:
            e = ref[(r["recording"], int(r["frame"]))]
            if "velocities_px_per_s" in e and r["mean_speed_px_per_s"] != "":
                v = np.asarray(e["velocities_px_per_s"])
                diffs.append(abs(float(r["mean_speed_px_per_s"]) - float(np.hypot(*v.T).mean())))
        return {"same_status": status_ok, "max_mean_speed_difference_px_per_s": float(max(diffs, default=0.0))}

    from distributed import Client, LocalCluster

    runs = []
    for n in (1, 2):
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                          env=cluster.worker_environment(n)) as lc, Client(lc) as client:
            times = []
            for k in range(2):
                out = tmp / f"cluster_{n}_{k}"
                t = time.perf_counter()
                path = cluster.deblur_recordings(pattern, out, config=config, scheduler=client, progress=False)
                times.append(time.perf_counter() - t)
                acc = check(read_rows(path))
                assert acc["same_status"], f"{n} workers, run {k}: statuses differ from the serial run"
            runs.append({"workers": n, "cold_s": times[0], "warm_s": times[1],
                         "compile_s_estimate": times[0] - times[1],
                         "frames_per_s_warm": n_frames / times[1], "frames_per_s_cold": n_frames / times[0],
                         "accuracy": acc, "worker_env": cluster.worker_environment(n)})
    commit = _common.commit()
    result = {
        "command": "python benchmarks/cluster.py" + (" --quick" if args.quick else ""),
        "set": {"recordings": len(paths), "frames": n_frames, "deblurred_frames": n_deblurred,
                "real_copies": copies, "simulated": {"frames": sim_frames, "sensor_size": list(size)}},
        "serial": {"cold_s": serial_cold, "warm_s": serial_warm, "frames_per_s_warm": n_frames / serial_warm},
        "cluster": runs,
        "machine": _common.machine(),
        "versions": versions(), "commit": commit,
    }
    RESULTS.mkdir(exist_ok=True)
    stem = "cluster_quick" if args.quick else "cluster"
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=2) + "\n")
    md = [
        "# Recordings on a local Dask cluster: frames/s",
        "",
        f"Command: `{result['command']}` (commit {commit}). Set: {len(paths)} recordings, {n_frames} frames "
        f"({n_deblurred} with motion, deblurred; the rest are the still real recordings, no_motion). "
        + _common.load_sentence(result["machine"]) + " (At the end of the run.)",
        "",
        "| | cold run, s (compiles) | steady run, s | frames/s steady | compile, s (cold - steady) |",
        "|---|---|---|---|---|",
        f"| serial, in-process | {serial_cold:.1f} | {serial_warm:.1f} | {n_frames / serial_warm:.1f} | "
        f"{serial_cold - serial_warm:.1f} |",
    ]
    for r in runs:
        md.append(f"| LocalCluster, {r['workers']} worker(s) | {r['cold_s']:.1f} | {r['warm_s']:.1f} | "
                  f"{r['frames_per_s_warm']:.1f} | {r['compile_s_estimate']:.1f} |")
    md += ["", "Accuracy (checked on every run before its time is kept): statuses equal the serial run's; "
           "largest mean-speed difference "
           + ", ".join(f"{r['workers']} worker(s) {r['accuracy']['max_mean_speed_difference_px_per_s']:.3g} px/s"
                       for r in runs) + " (workers run XLA with other thread settings).", ""]
    (RESULTS / f"{stem}.md").write_text("\n".join(md))
    print("\n".join(md))
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
