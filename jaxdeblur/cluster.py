"""Many recordings on a Dask cluster: one task per recording, or per chunk of a long one.

`deblur_recordings(pattern, out_dir)` expands the glob, cuts the work into units (a recording,
or `chunk_frames` frames of one), and runs `pipeline.deblur_recording` on each unit as one Dask
task. Without a scheduler address it starts a `distributed.LocalCluster` of `n_workers`
processes with one thread each; with one (`"tcp://host:8786"`) it uses that cluster.

Why one process per worker and a module-level task function: a worker is a long-lived Python
process, so the jit caches of the estimator and the deconvolution persist from task to task. A
worker compiles each program (one per window bucket, image size and method) once, on its first
frame that needs it, and every later frame and task reuses it. The task function
(`deblur_unit`) is pickled by reference, so there is no fresh closure, and no fresh jit cache,
per task.

Threads: XLA's CPU runtime sizes its thread pool to the machine, so `n_workers` processes would
each start one thread per core. The local cluster gives every worker `cores // n_workers`
threads (OpenMP/BLAS, and XLA's Eigen pool off when that is 1); workers of an existing cluster
keep whatever their environment sets (see `worker_environment` to start them the same way).

Fusion (`fuse = K > 0`) with chunks: each chunk is deblurred with `K` frames of overlap on each
side (in a scratch folder), so that its frames are fused with the same neighbours as in a whole
run; only the chunk's own frames are kept. The overlap frames are deblurred twice (`2K` extra
per chunk).

Outputs: `out_dir/<recording stem>/frame_NNNNN.png` and the engine's per-unit JSON report
(`report.json`, or `report_frames_SSSSS_EEEEE.json` per chunk), and `out_dir/results.csv`,
one row per frame plus one per failed unit. Every file is written atomically.
"""

import asyncio
import contextlib
import csv
import dataclasses
import glob as _glob
import functools
import json
import logging
import os
import pathlib
import shutil
import time
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from ._errors import InputError
from ._recording import open_recording
from ._status import FrameStatus
from .io import atomic_write
from .pipeline import DeblurConfig

#: Columns of `results.csv`, in order.
RESULT_COLUMNS = (
    "recording", "unit", "frame", "status", "events_in_exposure", "exposure_begin_s",
    "exposure_end_s", "mean_speed_px_per_s", "max_speed_px_per_s", "kernel_size",
    "windows_solved", "time_kernel_s", "time_deconvolve_s", "time_total_s", "output", "error",
)


@dataclasses.dataclass(frozen=True)
class Unit:
    """One task: a recording, or the frames `[start, stop)` of one.

    Attributes:
        recording: path of the recording.
        name: output folder under `out_dir` (the recording's stem, made unique).
        frames: `(start, stop)`, or None for the whole recording.
        overlap: frames of context on each side (fusion), deblurred but not kept.
    """

    recording: str
    name: str
    frames: tuple[int, int] | None = None
    overlap: int = 0

    @property
    def label(self) -> str:
        if self.frames is None:
            return "all"
        return f"frames {self.frames[0]}-{self.frames[1] - 1}"


# ------------------------------------------------------------------------------ cluster


def worker_environment(n_workers: int) -> dict[str, str]:
    """Environment for `n_workers` jax worker processes sharing this machine's cores.

    Each gets `max(1, cores // n_workers)` OpenMP/BLAS threads; with one core each, XLA's
    multi-threaded Eigen pool is switched off (`--xla_cpu_multi_thread_eigen=false
    intra_op_parallelism_threads=1`) so that the processes do not oversubscribe the cores.
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    per = max(1, cores // max(1, n_workers))
    env = {k: str(per) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    if per == 1:
        flags = os.environ.get("XLA_FLAGS", "")
        extra = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
        env["XLA_FLAGS"] = f"{flags} {extra}".strip() if extra not in flags else flags
    return env


@contextlib.contextmanager
def connect(scheduler=None, n_workers: int = 2) -> Iterator[Any]:
    """A `distributed.Client`: to `scheduler` (an address, or a `Client` that is kept open),
    or to a fresh `LocalCluster(n_workers, threads_per_worker=1, processes=True)` that is
    closed on exit."""
    from distributed import Client, LocalCluster

    if scheduler is not None and not isinstance(scheduler, str):
        yield scheduler  # a Client the caller owns
        return
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as err:
            raise InputError(f"cannot reach the Dask scheduler at {scheduler}: {err}") from None
        with client:
            yield client
        return
    if n_workers < 1:
        raise InputError(f"the number of workers must be at least 1, got {n_workers}")
    cluster = LocalCluster(
        n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None,
        env=worker_environment(n_workers), silence_logs=logging.CRITICAL,
    )
    with cluster, Client(cluster) as client:
        yield client


def run_tasks(client, fn, items: Sequence, *, retries: int, progress: bool, desc: str, args=()):
    """Submit `fn(item, *args)` for every item; yield `(index, result, error)` as they finish.

    `error` is None on success, else a one-line `"Type: message"` after `retries` retries.
    """
    from distributed import as_completed
    from tqdm import tqdm

    futures = [client.submit(fn, item, *args, retries=retries, pure=False) for item in items]
    index = {f.key: i for i, f in enumerate(futures)}
    with tqdm(total=len(futures), desc=desc, unit="task", disable=not progress) as bar:
        for fut in as_completed(futures):
            i = index[fut.key]
            if fut.status == "finished":
                yield i, fut.result(), None
            else:
                try:  # an error after its retries (KilledWorker when its worker kept dying)
                    err = fut.exception()
                except (Exception, asyncio.CancelledError) as e:  # cancelled (the scheduler lost it)
                    err = e
                yield i, None, f"{type(err).__name__}: {' '.join(str(err).split())}"
            fut.release()
            bar.update(1)


# ------------------------------------------------------------------------------ units


def expand(pattern: str) -> list[pathlib.Path]:
    """The recordings `pattern` matches (`**` recurses), sorted; InputError if none."""
    paths = sorted(pathlib.Path(p) for p in _glob.glob(os.path.expanduser(pattern), recursive=True))
    paths = [p for p in paths if not p.is_dir()]
    if not paths:
        raise InputError(f"no recordings match {pattern!r}")
    return paths


def output_names(paths: Sequence[pathlib.Path]) -> list[str]:
    """Output folder per recording: its stem, with `_2`, `_3`, ... where stems repeat."""
    seen: dict[str, int] = {}
    out = []
    for p in paths:
        n = seen.get(p.stem, 0) + 1
        seen[p.stem] = n
        out.append(p.stem if n == 1 else f"{p.stem}_{n}")
    return out


def count_frames(path) -> int:
    """Frames in a recording (AEDAT4 or HDF5), without decoding them where the reader allows."""
    with open_recording(path) as rec:
        return len(rec)


def make_units(paths: Sequence[pathlib.Path], chunk_frames: int | None, fuse: int = 0) -> list[Unit]:
    """Units of work: whole recordings, or chunks of `chunk_frames` frames.

    A recording whose frames cannot be counted (unreadable, truncated) becomes one whole unit:
    its task then fails with the reader's message and is reported, while the others run.
    """
    if chunk_frames is not None and chunk_frames < 1:
        raise InputError(f"chunk size must be at least 1 frame, got {chunk_frames}")
    units = []
    for path, name in zip(paths, output_names(paths)):
        n = None
        if chunk_frames is not None:
            try:
                n = count_frames(path)
            except Exception:  # reported when its task fails
                n = None
        if n is None or n <= chunk_frames:
            units.append(Unit(str(path), name))
            continue
        for start in range(0, n, chunk_frames):
            units.append(Unit(str(path), name, (start, min(start + chunk_frames, n)), overlap=fuse))
    return units


# ------------------------------------------------------------------------------ the task


def _kernel_size(entry: dict, n_windows: int) -> int | None:
    """The kernel's side, px: from the engine's entry, or rebuilt from its velocities (the
    kernel is a deterministic function of them and the window spacing, `_estimate.finish_estimate`)."""
    if "kernel_size" in entry:
        return int(entry["kernel_size"])
    v = entry.get("velocities_px_per_s")
    if v is None:
        return None
    from ._kernel import rasterise_kernel
    from ._trajectory import dense_trajectory, samples_for

    v = np.asarray(v, np.float64)
    if not np.any(v):
        return 1
    t0, t1 = entry["exposure_s"]
    spacing = (t1 - t0) / n_windows
    _, disp = dense_trajectory(v, spacing, samples_per_interval=samples_for(v, spacing))
    return int(rasterise_kernel(np.asarray(disp, np.float64)).shape[0])


def _row(unit: Unit, entry: dict, n_windows: int, out_dir: pathlib.Path) -> dict:
    timings = entry.get("timings_s", {})
    v = np.asarray(entry.get("velocities_px_per_s", np.zeros((0, 2))), np.float64).reshape(-1, 2)
    speed = np.hypot(v[:, 0], v[:, 1])
    kernel_t = sum(t for k, t in timings.items() if k.startswith("kernel_"))
    results = entry.get("window_results")
    return {
        "recording": unit.recording,
        "unit": unit.label,
        "frame": entry["frame"],
        "status": entry["status"],
        "events_in_exposure": entry["events_in_exposure"],
        "exposure_begin_s": repr(float(entry["exposure_s"][0])),
        "exposure_end_s": repr(float(entry["exposure_s"][1])),
        "mean_speed_px_per_s": f"{speed.mean():.6g}" if speed.size else "",
        "max_speed_px_per_s": f"{speed.max():.6g}" if speed.size else "",
        "kernel_size": _kernel_size(entry, n_windows) or "",
        "windows_solved": "" if results is None else sum(r in ("successful", "max_steps_reached",
                                                                "re_solved") for r in results),
        "time_kernel_s": f"{kernel_t:.4f}",
        "time_deconvolve_s": f"{timings.get('deconvolve', 0.0):.4f}",
        "time_total_s": f"{sum(timings.values()):.4f}",
        "output": str(out_dir / unit.name / entry["output"]),
        "error": "",
    }


def deblur_unit(unit: Unit, out_dir: str, config: DeblurConfig, fuse: int) -> dict:
    """The Dask task: deblur one unit with the engine; the per-frame result rows.

    Module-level on purpose (pickled by reference: the worker's jit caches are reused). Bad
    input (`InputError`: a truncated file, no frames) is returned, not raised: it would fail
    the same way on every retry; other exceptions raise, and Dask retries them.
    """
    start = time.perf_counter()
    try:
        rows = _deblur_unit_rows(unit, out_dir, config, fuse)
    except InputError as err:
        return {"rows": [], "error": f"InputError: {' '.join(str(err).split())}",
                "seconds": time.perf_counter() - start, "pid": os.getpid()}
    return {"rows": rows, "error": None, "seconds": time.perf_counter() - start, "pid": os.getpid()}


def _deblur_unit_rows(unit: Unit, out_dir: str, config: DeblurConfig, fuse: int) -> list[dict]:
    from .pipeline import deblur_recording, write_json

    root = pathlib.Path(out_dir)
    final = root / unit.name
    final.mkdir(parents=True, exist_ok=True)
    # Workers run units side by side, each on its share of the cores: a unit's frames go one at a time.
    deblur_recording = functools.partial(deblur_recording, overlap=False)
    if unit.frames is None:
        entries = deblur_recording(unit.recording, final, config=config, fuse=fuse, progress=False)
    elif fuse == 0 or unit.overlap == 0:
        entries = deblur_recording(unit.recording, final, config=config, fuse=fuse, progress=False,
                                   frames=unit.frames)
    else:
        # Deblur with the neighbours fusion needs, in a scratch folder; keep the chunk's frames.
        a, b = unit.frames
        lo, hi = max(0, a - unit.overlap), b + unit.overlap
        scratch = final / f".chunk_{a:05d}_{b:05d}"
        shutil.rmtree(scratch, ignore_errors=True)
        try:
            entries = deblur_recording(unit.recording, scratch, config=config, fuse=fuse,
                                       progress=False, frames=(lo, hi))
            entries = [e for e in entries if a <= e["frame"] < b]
            for e in entries:
                os.replace(scratch / e["output"], final / e["output"])
            rep = json.loads(next(scratch.glob("report_frames_*.json")).read_text())
            rep["fusion_context_frames"] = rep.get("frames_range")  # deblurred for the neighbours
            rep.update(frames_range=[a, b], frames=entries)
            write_json(final / f"report_frames_{a:05d}_{b:05d}.json", rep)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
    return [_row(unit, e, config.kernel.n_windows, root) for e in entries]


def _failed_row(unit: Unit, error: str) -> dict:
    row = dict.fromkeys(RESULT_COLUMNS, "")
    row.update(recording=unit.recording, unit=unit.label, status=FrameStatus.FAILED, error=error)
    return row


def write_csv(path, rows: Sequence[dict], columns: Sequence[str]) -> None:
    """Write `rows` (dicts) as CSV with a header, atomically."""
    with atomic_write(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(columns), extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


@dataclasses.dataclass(frozen=True)
class RunSummary:
    """What `deblur_recordings` did (`last_run` holds the latest one).

    Attributes:
        path: the results table (`out_dir/results.csv`).
        n_units, n_frames: units run and frames written.
        failed: `(recording, unit label, error)` per failed unit.
        seconds: wall time of the cluster part (submit to last result), s.
        unit_seconds: per successful unit, its task's run time on the worker, s.
    """

    path: pathlib.Path
    n_units: int
    n_frames: int
    failed: tuple[tuple[str, str, str], ...]
    seconds: float
    unit_seconds: tuple[float, ...]


last_run: RunSummary | None = None


def deblur_recordings(
    pattern: str,
    out_dir,
    *,
    config: DeblurConfig = DeblurConfig(),
    scheduler=None,
    n_workers: int = 2,
    chunk_frames: int | None = None,
    fuse: int = 0,
    retries: int = 2,
    progress: bool = True,
) -> pathlib.Path:
    """Deblur every recording that `pattern` matches, on a Dask cluster.

    Arguments:
        pattern: a glob (`**` recurses), e.g. `"data/*.aedat4"`; matches are sorted.
        out_dir: output folder; recording `R` goes to `out_dir/<R's stem>/`.
        config: `DeblurConfig` for every frame.
        scheduler: a Dask scheduler address (`"tcp://host:8786"`), or a `distributed.Client`
            (left open); None starts a local cluster of `n_workers` processes.
        n_workers: workers of the local cluster (ignored with `scheduler`).
        chunk_frames: cut recordings longer than this into chunks of this many frames, one
            task each (None: one task per recording).
        fuse: fuse `K` restored neighbours onto each frame (`deblur_recording`); chunks then
            carry `K` frames of overlap on each side.
        retries: times a failed task is retried before it is reported as failed.
        progress: a progress bar over finished tasks.

    Returns:
        The path of `out_dir/results.csv`: one row per frame (columns `RESULT_COLUMNS`), and one
        row with status `failed` and the error per unit that failed after its retries (the other
        units still complete). `jaxdeblur.cluster.last_run` holds a `RunSummary`.

    Raises:
        InputError: the glob matches nothing, or bad options.
    """
    global last_run
    paths = expand(pattern)
    if fuse < 0:
        raise InputError(f"fuse must be 0 or more, got {fuse}")
    if retries < 0:
        raise InputError(f"retries must be 0 or more, got {retries}")
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    units = make_units(paths, chunk_frames, fuse)
    rows: list[dict] = []
    failed: list[tuple[str, str, str]] = []
    unit_seconds: list[float] = []
    with connect(scheduler, n_workers) as client:
        start = time.perf_counter()
        for i, result, error in run_tasks(client, deblur_unit, units, retries=retries, progress=progress,
                                          desc="deblurring recordings", args=(str(out), config, fuse)):
            error = error or result["error"]
            if error is None:
                rows.extend(result["rows"])
                unit_seconds.append(result["seconds"])
            else:
                rows.append(_failed_row(units[i], error))
                failed.append((units[i].recording, units[i].label, error))
        seconds = time.perf_counter() - start
    rows.sort(key=lambda r: (r["recording"], -1 if r["frame"] == "" else r["frame"]))
    path = out / "results.csv"
    write_csv(path, rows, RESULT_COLUMNS)
    n_frames = sum(r["status"] != FrameStatus.FAILED for r in rows)
    last_run = RunSummary(path, len(units), n_frames, tuple(failed), seconds, tuple(unit_seconds))
    return path
