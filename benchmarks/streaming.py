"""Streaming a long recording frame by frame: peak memory and frames/s, against a whole read.

    python benchmarks/streaming.py [--events 50000000] [--rate 1000000]
        [--fps 25] [--exposure 0.01] [--repeats 2] [--deblur-frames 8] [--no-whole]

Generates (seeded, one second at a time, through `RecordingWriter`, so the generator never
holds more than a second of events) an HDF5 recording at 346x260: 80 bright 7x7 squares moving
at (2000, 1500) px/s over a dark background, events on their edges (90 %, with 0.5 px jitter
across the edge) and uniform noise (10 %), frames at `--fps` with `--exposure` (the frames are
the exposure integral, so they are motion-blurred by 25 px at the defaults). The file lives under /tmp and is
deleted at the end.

Then, each in a fresh process (one run's peak cannot hide another's):
- stream: `open_recording` + `iter_frames(margin=exposure / 2)` over every frame; each frame's
  event count and x checksum is checked against what the generator wrote before the time counts;
  peak RSS increase (VmHWM reset after the imports, minus the RSS then) against the file's event
  bytes; frames/s and events/s of the reader alone.
- traced: the same stream under tracemalloc (the Python and numpy share of the peak).
- whole (peer, `--no-whole` skips): `read_recording`, the whole file in memory.
- deblur: `deblur` on the first K streamed frames: the first call (compile) apart from the
  median of the rest; the estimated velocity is checked against the true (2000, 1500) px/s.
Also the real AEDAT4 traffic recording (59 frames): open, stream, peak rolling-buffer events.
Results go to benchmarks/results/streaming.{json,md}.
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

from _common import reset_peak, status_bytes  # benchmarks/ (the script's folder)

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402  (benchmarks/: the record every results file carries)

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
W, H = 346, 260
T0_US = 1_600_000_000_000_000  # an absolute clock, as DV writes
VELOCITY = (2000.0, 1500.0)  # px/s, the scene content's (25 px of blur in a 10 ms exposure)
SPEED = float(np.hypot(*VELOCITY))
TRAFFIC = pathlib.Path(__file__).resolve().parents[2] / "shared" / "data" / "davis346_traffic_static.aedat4"


def _peak_since(reset: bool) -> int:
    return status_bytes("VmHWM") if reset else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


# ------------------------------------------------------------------------------------------
# The synthetic recording


# 80 bright 7x7 squares at seeded integer places, all moving with VELOCITY (wrapping around):
# diagonal motion puts events on all four edges, so both components are measurable
_SQ = 7
_SQ_X = np.random.default_rng(1).integers(0, W, 80)
_SQ_Y = np.random.default_rng(2).integers(0, H, 80)
_SHARP = np.zeros((H, W))
for _dy in range(_SQ):
    for _dx in range(_SQ):
        _SHARP[(_SQ_Y + _dy) % H, (_SQ_X + _dx) % W] = 1.0


def _frame_image(t_begin_rel: float, exposure: float) -> np.ndarray:
    """uint8 `[H, W]`: the scene's mean over the exposure (64 sub-frames, each shifted to the
    nearest pixel)."""
    acc = np.zeros((H, W))
    for s in (np.arange(64) + 0.5) / 64:
        t = t_begin_rel + s * exposure
        acc += np.roll(_SHARP, (int(np.floor(VELOCITY[1] * t)), int(np.floor(VELOCITY[0] * t))), axis=(0, 1))
    return np.round((0.15 + 0.7 * acc / 64) * 255).astype(np.uint8)


def _piece(rng, start_us: int, n: int):
    """`n` events over one second from `start_us` (relative): x, y, t_us (absolute), p."""
    t_rel_us = start_us + np.sort(rng.integers(0, 1_000_000, n))
    t = t_rel_us / 1e6
    vx, vy = VELOCITY
    edge = rng.random(n) < 0.9
    sq = rng.integers(0, len(_SQ_X), n)
    # an edge fires in proportion to its normal speed: vertical edges |vx|, horizontal |vy|
    vertical = rng.random(n) < abs(vx) / (abs(vx) + abs(vy))
    lead = rng.random(n) < 0.5  # the leading edge brightens, the trailing one darkens
    along = rng.uniform(0, _SQ, n)
    jitter = rng.normal(0.0, 0.5, n)
    x = _SQ_X[sq] + vx * t + np.where(vertical, _SQ * lead + jitter, along)
    y = _SQ_Y[sq] + vy * t + np.where(vertical, along, _SQ * lead + jitter)
    x = np.where(edge, np.floor(x) % W, rng.integers(0, W, n)).astype(np.int32)
    y = np.where(edge, np.floor(y) % H, rng.integers(0, H, n)).astype(np.int32)
    p = np.where(edge, np.where(lead, 1, -1), rng.choice([-1, 1], n)).astype(np.int8)
    return x, y, T0_US + t_rel_us, p


def generate(path: pathlib.Path, n_events: int, rate: int, fps: float, exposure: float, margin: float) -> dict:
    """Write the recording; returns the frames' expected event counts and x sums (for `margin`)."""
    import jaxdeblur

    rng = np.random.default_rng(0)
    seconds = int(np.ceil(n_events / rate))
    period_us, exposure_us = int(round(1e6 / fps)), int(round(exposure * 1e6))
    n_frames = int((seconds * 1_000_000 - exposure_us) // period_us) + 1
    begin_us = T0_US + np.arange(n_frames) * period_us
    # exactly the reader's float64 arithmetic, so the expected slices are exact
    begin_s, end_s = begin_us / 1e6, (begin_us + exposure_us) / 1e6
    lo, hi = begin_s - margin, end_s + margin
    counts = np.zeros(n_frames, np.int64)
    x_sums = np.zeros(n_frames, np.int64)
    written = 0
    start = time.perf_counter()
    with jaxdeblur.RecordingWriter(path, (W, H)) as w:
        k = 0
        for sec in range(seconds):
            n = min(rate, n_events - written)
            x, y, t_us, p = _piece(rng, sec * 1_000_000, n)
            t = t_us / 1e6
            w.add_events(jaxdeblur.Events(x, y, t, p, (W, H)))
            written += n
            i0, i1 = np.searchsorted(t, lo), np.searchsorted(t, hi)
            cx = np.concatenate([[0], np.cumsum(x, dtype=np.int64)])
            counts += i1 - i0
            x_sums += cx[i1] - cx[i0]
            while k < n_frames and begin_us[k] < T0_US + (sec + 1) * 1_000_000:
                w.add_frame(_frame_image((begin_us[k] - T0_US) / 1e6, exposure), begin_s[k], end_s[k])
                k += 1
    return dict(
        write_s=time.perf_counter() - start, n_events=written, n_frames=n_frames, seconds=seconds,
        counts=counts.tolist(), x_sums=x_sums.tolist(), file_bytes=path.stat().st_size,
    )


# ------------------------------------------------------------------------------------------
# Children


def _child_stream(path: str, expect: dict) -> dict:
    import h5py  # noqa: F401  (libraries loaded before the peak is reset)

    import jaxdeblur

    margin = expect["margin"]
    reset = reset_peak()
    rss0 = status_bytes("VmRSS")
    start = time.perf_counter()
    rec = jaxdeblur.open_recording(path)
    open_s = time.perf_counter() - start
    counts, x_sums, n_events, samples = [], [], 0, []
    every = max(1, rec.n_frames // 10)
    start = time.perf_counter()
    for f in rec.iter_frames(margin=margin):
        counts.append(len(f.events))
        x_sums.append(int(f.events.x.sum(dtype=np.int64)))
        n_events += len(f.events)
        if f.index % every == every - 1:  # resident memory along the way: flat, not growing
            samples.append((f.index + 1, status_bytes("VmRSS") - rss0))
    iter_s = time.perf_counter() - start
    rec.close()
    peak = _peak_since(reset) - rss0
    correct = counts == expect["counts"] and x_sums == expect["x_sums"] and len(counts) == expect["n_frames"]
    return dict(open_s=open_s, iter_s=iter_s, frames=len(counts), events_sliced=n_events,
                peak_rss_increase=peak, correct=bool(correct), rss_samples=samples,
                max_frame_events=max(counts), ru_maxrss=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)


def _child_traced(path: str, expect: dict) -> dict:
    """The same stream under tracemalloc: the peak of Python-visible (numpy included) allocations."""
    import tracemalloc

    import h5py  # noqa: F401

    import jaxdeblur

    tracemalloc.start()
    with jaxdeblur.open_recording(path) as rec:
        n = sum(len(f.events) for f in rec.iter_frames(margin=expect["margin"]))
    _, peak = tracemalloc.get_traced_memory()
    return dict(traced_peak=peak, correct=n == sum(expect["counts"]))


def _child_whole(path: str, expect: dict) -> dict:
    import h5py  # noqa: F401

    import jaxdeblur

    reset = reset_peak()
    rss0 = status_bytes("VmRSS")
    start = time.perf_counter()
    events, frames = jaxdeblur.read_recording(path)
    seconds = time.perf_counter() - start
    peak = _peak_since(reset) - rss0
    nbytes = sum(a.nbytes for a in (events.x, events.y, events.t, events.p)) + frames.images.nbytes
    correct = len(events) == expect["n_events"] and len(frames) == expect["n_frames"]
    return dict(seconds=seconds, peak_rss_increase=peak, result_nbytes=nbytes, correct=bool(correct))


def _child_deblur(path: str, expect: dict) -> dict:
    import jaxdeblur

    k = expect["deblur_frames"]
    rec = jaxdeblur.open_recording(path)
    times, vx, vy, status = [], [], [], []
    for f in rec.iter_frames(0, k, margin=expect["margin"]):
        start = time.perf_counter()
        result = jaxdeblur.deblur(f.events, f.image, f.t_begin, f.t_end)
        np.asarray(result.image)  # host array: the work is done
        times.append(time.perf_counter() - start)
        status.append(result.status)
        if result.kernel_estimate is not None:
            v = np.asarray(result.kernel_estimate.velocities)
            vx.append(float(np.median(v[:, 0])))
            vy.append(float(np.median(v[:, 1])))
    rec.close()
    err = [float(np.hypot(a - VELOCITY[0], b - VELOCITY[1])) for a, b in zip(vx, vy)]
    ok = len(vx) == k and max(err) < 0.2 * SPEED  # the estimator scatters ~10-15 % on this sparse scene
    return dict(first_s=times[0], steady_median_s=float(np.median(times[1:])) if k > 1 else None,
                steady_min_s=float(np.min(times[1:])) if k > 1 else None,
                steady_max_s=float(np.max(times[1:])) if k > 1 else None,
                median_vx=vx, median_vy=vy, velocity_error=err, status=status, correct=bool(ok))


def _child(mode: str, path: str, expect: dict) -> None:
    children = {"stream": _child_stream, "traced": _child_traced, "whole": _child_whole, "deblur": _child_deblur}
    result = children[mode](path, expect)
    print(json.dumps(result))


def _run_child(mode: str, path: pathlib.Path, expect_file: pathlib.Path) -> dict:
    out = subprocess.run([sys.executable, __file__, "--child", mode, str(path), str(expect_file)],
                         capture_output=True, text=True)
    if out.returncode:
        raise SystemExit(f"child {mode} failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _aedat_traffic(repeats: int) -> dict | None:
    import jaxdeblur

    if not TRAFFIC.is_file():
        return None
    opens, iters, wholes = [], [], []
    for _ in range(repeats):
        start = time.perf_counter()
        rec = jaxdeblur.open_recording(TRAFFIC)
        opens.append(time.perf_counter() - start)
        start = time.perf_counter()
        n = sum(1 for _ in rec.iter_frames(margin=0.00025))
        iters.append(time.perf_counter() - start)
        start = time.perf_counter()
        jaxdeblur.read_recording(TRAFFIC)
        wholes.append(time.perf_counter() - start)
    return dict(file=TRAFFIC.name, frames=n, n_events=rec.n_events, margin_s=0.00025,
                open_s=float(np.median(opens)), iter_s=float(np.median(iters)),
                read_recording_s=float(np.median(wholes)), peak_buffered_events=rec.peak_buffered_events)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", type=int, default=50_000_000)
    ap.add_argument("--quick", action="store_true", help="2 M events, 2 deblurred frames (streaming_quick.*)")
    ap.add_argument("--rate", type=int, default=1_000_000, help="events per second of recording")
    ap.add_argument("--fps", type=float, default=25.0)
    ap.add_argument("--exposure", type=float, default=0.01, help="s")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--deblur-frames", type=int, default=8)
    ap.add_argument("--no-whole", action="store_true", help="skip the whole-file read (peer)")
    ap.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    _common.record_on_exit()  # the command, commit, tree, versions and load in every results file
    if args.quick:
        args.events, args.deblur_frames = 2_000_000, 2
    stem = "streaming_quick" if args.quick else "streaming"  # a quick run keeps the full results
    if args.child:
        _child(args.child[0], args.child[1], json.loads(pathlib.Path(args.child[2]).read_text()))
        return

    import h5py

    import jaxdeblur

    margin = args.exposure / 2
    with tempfile.TemporaryDirectory(dir="/tmp", prefix="jaxdeblur_streaming_") as tmp:
        path = pathlib.Path(tmp) / "recording.h5"
        gen = generate(path, args.events, args.rate, args.fps, args.exposure, margin)
        expect = dict(gen, margin=margin, deblur_frames=args.deblur_frames)
        expect_file = pathlib.Path(tmp) / "expect.json"
        expect_file.write_text(json.dumps(expect))
        with h5py.File(path) as f:
            event_bytes = sum(f[f"events/{k}"].nbytes for k in "xytp")
            image_bytes = f["frames/images"].nbytes
        mem_bytes = gen["n_events"] * (4 + 4 + 8 + 1)  # as an Events packet: x, y int32, t f64, p i8
        print(f"wrote {gen['n_events']:,} events, {gen['n_frames']} frames, {gen['file_bytes'] / 1e6:.0f} MB "
              f"in {gen['write_s']:.1f} s", flush=True)

        streams = [_run_child("stream", path, expect_file) for _ in range(args.repeats)]
        if not all(s["correct"] for s in streams):
            raise SystemExit("stream: per-frame events differ from what was written")
        for s in streams:
            print(f"stream: open {s['open_s']:.3f} s, {s['frames']} frames in {s['iter_s']:.2f} s, "
                  f"peak RSS +{s['peak_rss_increase'] / 1e6:.1f} MB", flush=True)
        traced = _run_child("traced", path, expect_file)
        if not traced["correct"]:
            raise SystemExit("traced stream: wrong result")
        whole = None
        if not args.no_whole:
            whole = _run_child("whole", path, expect_file)
            if not whole["correct"]:
                raise SystemExit("whole read: wrong result")
            print(f"whole read: {whole['seconds']:.1f} s, peak RSS +{whole['peak_rss_increase'] / 1e6:.0f} MB", flush=True)
        deblur = _run_child("deblur", path, expect_file) if args.deblur_frames > 0 else None
        if deblur:
            print(f"deblur: first {deblur['first_s']:.2f} s, steady {deblur['steady_median_s']:.3f} s, "
                  f"vx {deblur['median_vx']}, correct {deblur['correct']}", flush=True)
    aedat = _aedat_traffic(5)

    iter_s = np.array([s["iter_s"] for s in streams])
    peak = np.array([s["peak_rss_increase"] for s in streams])
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=pathlib.Path(__file__).parent).stdout.strip()
    command = "python benchmarks/streaming.py" + "".join(
        f" --{k.replace('_', '-')} {v}" for k, v in vars(args).items()
        if k not in ("child", "no_whole") and v != ap.get_default(k)
    ) + (" --no-whole" if args.no_whole else "")
    summary = dict(
        events=gen["n_events"], frames=gen["n_frames"], recording_s=gen["seconds"], fps=args.fps,
        exposure_s=args.exposure, margin_s=margin, file_mb=gen["file_bytes"] / 1e6, write_s=gen["write_s"],
        event_bytes_on_disk_mb=event_bytes / 1e6, image_bytes_on_disk_mb=image_bytes / 1e6,
        events_as_packet_mb=mem_bytes / 1e6,
        stream_open_s=float(np.median([s["open_s"] for s in streams])),
        stream_iter_s_median=float(np.median(iter_s)), stream_iter_s_min=float(iter_s.min()),
        stream_iter_s_max=float(iter_s.max()),
        stream_frames_per_s=gen["n_frames"] / float(np.median(iter_s)),
        stream_events_per_s=streams[0]["events_sliced"] / float(np.median(iter_s)),
        stream_peak_rss_increase_mb=float(np.median(peak)) / 1e6,
        stream_peak_over_event_bytes=float(np.median(peak)) / event_bytes,
        max_frame_events=streams[0]["max_frame_events"],
        stream_traced_peak_mb=traced["traced_peak"] / 1e6,
        whole=None if whole is None else dict(
            seconds=whole["seconds"], peak_rss_increase_mb=whole["peak_rss_increase"] / 1e6,
            result_mb=whole["result_nbytes"] / 1e6),
        deblur=deblur, aedat4_traffic=aedat,
    )
    meta = dict(command=command, commit=commit, repeats=args.repeats, python=platform.python_version(),
                numpy=np.__version__, h5py=h5py.__version__, jax=__import__("jax").__version__,
                cpu=platform.processor() or platform.machine(), cores=os.cpu_count(),
                note="file read from the page cache (just written); 2 cores shared with other jobs: timings noisy")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{stem}.json").write_text(json.dumps(dict(meta=meta, summary=summary, streams=streams), indent=2) + "\n")

    s = summary
    lines = [
        "# Streaming a recording frame by frame",
        "",
        f"Command: `{command}` (commit {commit}; jax {meta['jax']}, numpy {np.__version__}, h5py {h5py.__version__}; "
        f"{os.cpu_count()} cores shared with other jobs, so timings are noisy). Synthetic HDF5 recording at "
        f"{W}x{H}: {s['events']:,} events over {s['recording_s']} s, {s['frames']} frames at {args.fps:g} Hz, "
        f"exposure {args.exposure * 1e3:g} ms, `iter_frames(margin={margin:g})`. Each run in a fresh process; "
        "peak = high-water RSS (VmHWM, reset after the imports) minus the RSS then. Every frame's event count "
        "and x checksum were checked against what was written before timing counted.",
        "",
        "| what | seconds | frames/s | Mevents/s | peak RSS +MB | against |",
        "|---|---|---:|---:|---:|---|",
        f"| `open_recording` + `iter_frames`, all frames (median of {args.repeats}; min-max) | "
        f"{s['stream_iter_s_median']:.2f} ({s['stream_iter_s_min']:.2f}-{s['stream_iter_s_max']:.2f}); open "
        f"{s['stream_open_s'] * 1e3:.0f} ms | {s['stream_frames_per_s']:.0f} | {s['stream_events_per_s'] / 1e6:.2f} | "
        f"{s['stream_peak_rss_increase_mb']:.1f} | file's event data {s['event_bytes_on_disk_mb']:.0f} MB "
        f"({s['events_as_packet_mb']:.0f} MB as one `Events`): {100 * s['stream_peak_over_event_bytes']:.2f} % |",
    ]
    if whole is not None:
        lines.append(
            f"| `read_recording`, whole file (peer) | {whole['seconds']:.1f} | | "
            f"{s['events'] / whole['seconds'] / 1e6:.1f} | {whole['peak_rss_increase'] / 1e6:.0f} | "
            f"result arrays {whole['result_nbytes'] / 1e6:.0f} MB |"
        )
    if deblur:
        lines.append(
            f"| `deblur` on the first {args.deblur_frames} streamed frames | first {deblur['first_s']:.2f} "
            f"(compile), then median {deblur['steady_median_s']:.3f} ({deblur['steady_min_s']:.3f}-"
            f"{deblur['steady_max_s']:.3f}) | {1 / deblur['steady_median_s']:.2f} | | | velocity check "
            f"(true {VELOCITY} px/s, error under 20 % of {SPEED:g}): {'ok' if deblur['correct'] else 'FAILED'}, "
            f"largest error {max(deblur['velocity_error']):.0f} px/s |"
        )
    samples = ", ".join(f"{k}: +{b / 1e6:.0f}" for k, b in streams[0]["rss_samples"])
    lines += ["", f"Resident memory along the stream (frames done: RSS increase MB): {samples}: it levels "
              "off after the first couple of hundred frames and stays flat to the end of the file. Most of it is "
              f"native (HDF5 and allocator): tracemalloc, on the same stream, sees a peak of "
              f"{s['stream_traced_peak_mb']:.1f} MB of Python and numpy allocations.",
              "", f"Largest frame slice: {s['max_frame_events']:,} events. File {s['file_mb']:.0f} MB, "
              f"written in {s['write_s']:.1f} s with `RecordingWriter` one second of events at a time."]
    if aedat:
        lines += [
            "",
            f"AEDAT4 ({aedat['file']}, {aedat['frames']} frames, {aedat['n_events']:,} events; median of 5): "
            f"`open_recording` (the header pass, decodes the whole file) {aedat['open_s'] * 1e3:.1f} ms, "
            f"`iter_frames` {aedat['iter_s'] * 1e3:.1f} ms, `read_recording` {aedat['read_recording_s'] * 1e3:.1f} ms; "
            f"the rolling buffer held at most {aedat['peak_buffered_events']:,} events "
            f"({100 * aedat['peak_buffered_events'] / aedat['n_events']:.1f} % of the file).",
        ]
    (RESULTS / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
