"""Event reading: wall time and peak memory for 10 M events, against the arrays' own size.

    python benchmarks/io_memory.py [--events 10000000] [--repeats 3] [--no-text]

Writes 10 M seeded events (640x480, 60 s, absolute us clock) to a temporary directory as DSEC
HDF5, npz and ECD text, then reads each in a fresh subprocess (so one read's peak cannot hide
another's): the whole file, and for HDF5 a 1 % time slice. Each child checks its result against
the known events (count, checksums) before its time counts, and reports the wall time and the
peak RSS increase (the high-water mark VmHWM, reset just before the read through
/proc/self/clear_refs, minus the RSS then). `np.loadtxt` on
the same text file is the peer for the text reader, and `Events(x, y, t, p)` on arrays already
in their final dtypes shows what the packet's own validation costs. Results go to
benchmarks/results/io_memory.{json,md}.
"""

import argparse
import json
import os
import pathlib
import platform
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

import _common  # benchmarks/ (the script's folder)
from _common import reset_peak, status_bytes

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
SENSOR = (640, 480)


def _child(mode: str, path: str, expect: dict) -> None:
    """Run one read and print a JSON line: seconds, peak RSS increase, arrays' nbytes, check."""
    import h5py  # noqa: F401  (a program reading events has its libraries loaded already:
    import jaxdeblur  # keep their import cost out of the read's peak)

    t_range = tuple(expect["t_range"]) if mode == "slice" else None
    if mode == "events":  # the Events constructor alone, on arrays already in their final dtypes
        src = jaxdeblur.read_events(path, sensor_size=SENSOR)
        arrays = (src.x.copy(), src.y.copy(), src.t.copy(), ((src.p + 1) // 2).astype(np.int8))
        del src
    # The imports' own peak (jax, h5py) would hide the read's: reset the high-water mark first.
    reset = reset_peak()
    rss0 = status_bytes("VmRSS")
    start = time.perf_counter()
    if mode == "loadtxt":
        rows = np.loadtxt(path)
        seconds = time.perf_counter() - start
        n, x_sum, t_first, t_last = len(rows), int(rows[:, 1].sum()), rows[0, 0], rows[-1, 0]
        nbytes = rows.nbytes
    else:
        if mode == "events":
            ev = jaxdeblur.Events(*arrays, SENSOR)
        else:
            ev = jaxdeblur.read_events(path, sensor_size=SENSOR, t_range=t_range)
        seconds = time.perf_counter() - start
        n, x_sum, t_first, t_last = len(ev), int(ev.x.sum(dtype=np.int64)), ev.t[0], ev.t[-1]
        nbytes = ev.x.nbytes + ev.y.nbytes + ev.t.nbytes + ev.p.nbytes
    peak = status_bytes("VmHWM") if reset else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    key = "slice" if mode == "slice" else "whole"
    ok = (n, x_sum) == tuple(expect[key][:2]) and t_first == expect[key][2] and t_last == expect[key][3]
    print(json.dumps(dict(seconds=seconds, peak_rss_increase=peak - rss0, nbytes=nbytes, n=n, correct=bool(ok))))


def _run_child(mode: str, path: pathlib.Path, expect: dict) -> dict:
    out = subprocess.run(
        [sys.executable, __file__, "--child", mode, str(path), json.dumps(expect)],
        capture_output=True, text=True,
    )
    if out.returncode:
        raise SystemExit(f"child {mode} {path} failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", type=int, default=10_000_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-text", action="store_true", help="skip the (slow) text format")
    ap.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    _common.record_on_exit()  # the command, commit, tree, versions and load in every results file
    if args.child:
        _child(args.child[0], args.child[1], json.loads(args.child[2]))
        return

    import h5py

    import jaxdeblur

    n = args.events
    rng = np.random.default_rng(0)
    t_us = 1_600_000_000_000_000 + np.sort(rng.integers(0, 60_000_000, n))
    events = jaxdeblur.Events(
        rng.integers(0, SENSOR[0], n), rng.integers(0, SENSOR[1], n), t_us / 1e6,
        rng.integers(0, 2, n), SENSOR,
    )
    i0, i1 = n // 2, n // 2 + n // 100  # a 1 % slice in the middle
    t_range = (float(events.t[i0]), float(events.t[i1]))
    j0, j1 = np.searchsorted(events.t, t_range)
    expect = dict(
        t_range=t_range,
        whole=[n, int(events.x.sum(dtype=np.int64)), float(events.t[0]), float(events.t[-1])],
        slice=[int(j1 - j0), int(events.x[j0:j1].sum(dtype=np.int64)), float(events.t[j0]), float(events.t[j1 - 1])],
    )
    arrays_nbytes = events.x.nbytes + events.y.nbytes + events.t.nbytes + events.p.nbytes

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        formats = [("hdf5", ".h5", ["whole", "slice", "events"]), ("npz", ".npz", ["whole"])]
        if not args.no_text:
            formats.append(("text", ".txt", ["whole", "loadtxt"]))
        for fmt, ext, modes in formats:
            path = pathlib.Path(tmp) / f"events{ext}"
            start = time.perf_counter()
            jaxdeblur.write_events(path, events)
            write_s = time.perf_counter() - start
            size = path.stat().st_size
            if fmt == "hdf5":
                with h5py.File(path) as f:
                    assert f["events/t"].shape == (n,)
            for mode in modes:
                runs = [_run_child(mode, path, expect) for _ in range(args.repeats)]
                if not all(r["correct"] for r in runs):
                    raise SystemExit(f"{fmt} {mode}: wrong result {runs}")
                secs = np.array([r["seconds"] for r in runs])
                peak = np.array([r["peak_rss_increase"] for r in runs])
                label = {"whole": "read_events, whole file", "slice": "read_events, t_range 1 %",
                         "loadtxt": "np.loadtxt (peer), whole file",
                         "events": "Events(x, y, t, p) alone (reference)"}[mode]
                rows.append(dict(
                    format=fmt, read=label, events=runs[0]["n"], file_mb=size / 1e6,
                    write_s=write_s if mode == modes[0] else None,
                    seconds_median=float(np.median(secs)), seconds_min=float(secs.min()),
                    seconds_max=float(secs.max()),
                    peak_rss_increase_mb=float(np.median(peak)) / 1e6,
                    result_nbytes_mb=runs[0]["nbytes"] / 1e6,
                    peak_over_result=float(np.median(peak)) / runs[0]["nbytes"],
                    events_per_s=runs[0]["n"] / float(np.median(secs)),
                ))
                print(f"{fmt:5s} {label:32s} {np.median(secs):7.3f} s  peak +{np.median(peak) / 1e6:7.1f} MB "
                      f"(result {runs[0]['nbytes'] / 1e6:.1f} MB)", flush=True)

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=pathlib.Path(__file__).parent).stdout.strip()
    import h5py as _h5

    meta = dict(
        command="python benchmarks/io_memory.py" + (" --no-text" if args.no_text else ""),
        events=n, arrays_nbytes_mb=arrays_nbytes / 1e6, repeats=args.repeats, commit=commit,
        python=platform.python_version(), numpy=np.__version__, h5py=_h5.__version__,
        cpu=platform.processor() or platform.machine(), cores=os.cpu_count(),
        note="files read from the page cache (just written); machine shared with other jobs, timings noisy",
    )
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "io_memory.json").write_text(json.dumps(dict(meta=meta, rows=rows), indent=2) + "\n")
    lines = [
        "# Event reading: time and peak memory",
        "",
        f"Command: `{meta['command']}` (commit {commit}; numpy {np.__version__}, h5py {_h5.__version__}, "
        f"{os.cpu_count()} cores shared with other jobs, so timings are noisy). {n:,} events "
        f"(640x480, 60 s); the returned arrays (x, y int32, t float64, p int8) take "
        f"{arrays_nbytes / 1e6:.0f} MB. Each read runs in a fresh process; median of {args.repeats}; "
        "peak = high-water RSS during the read (VmHWM, reset before it) minus RSS before it. "
        "Files are in the page cache.",
        "",
        "| format | read | events | file MB | write s | read s (min-max) | Mevents/s | peak RSS +MB | result MB | peak / result |",
        "|---|---|---:|---:|---:|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        write = f"{r['write_s']:.2f}" if r["write_s"] is not None else ""
        lines.append(
            f"| {r['format']} | {r['read']} | {r['events']:,} | {r['file_mb']:.0f} | {write} | "
            f"{r['seconds_median']:.3f} ({r['seconds_min']:.3f}-{r['seconds_max']:.3f}) | "
            f"{r['events_per_s'] / 1e6:.1f} | {r['peak_rss_increase_mb']:.0f} | {r['result_nbytes_mb']:.0f} | "
            f"{r['peak_over_result']:.2f} |"
        )
    (RESULTS / "io_memory.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
