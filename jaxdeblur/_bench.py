"""`jaxdeblur bench`: the throughput of this machine on a simulated scene, accuracy first.

For each event count, one simulated exposure (a scikit-image sample moved along a path, the
events thinned uniformly and seeded to that count) is deblurred stage by stage:

1. accuracy: the median per-window velocity error against the simulator's truth, and the
   PSNR of the input and of the result against the sharp frame (a speed figure is only worth
   reporting when these are right);
2. kernel estimation: the first call (compilation included, unless the persistent cache already
   holds the program), the warm-cache start (the same call after `forget_programs`: what a new
   process pays with the cache filled: tracing, and loading the compiled program; when the
   persistent cache is on, as it is for the command line) and the steady state (median of
   `repeats` after a warm-up);
3. deconvolution with the estimated kernel, the same way;
4. if `eventcv` (a Rust contrast-maximisation tool, `pip install eventcv`) is installed, its
   translation model on the same events and the same windows (our window centres and length)
   in the same run, timed the same way (first call, warm-up, median of `repeats`), with its own
   velocity error against the same truth. Inside both timers: slicing the exposure into windows
   and converting the events (ours: `estimate_kernel` from an `Events`; eventcv: `searchsorted`
   and `from_numpy` per window) and the per-window solves; ours also fits the trajectory and
   rasterises the kernel, which eventcv does not do.

The figures in `benchmarks/results/` come from the scripts in `benchmarks/`, which cover more
cases; this command is the quick check a user runs on their own machine.
"""

import os
import time
from typing import Any

import numpy as np

from ._deconv import AbstractDeconvolver, as_method, deconvolve
from ._estimate import KernelConfig, estimate_kernel
from ._events import Events
from ._metrics import psnr
from ._simulate import simulate


def _thin(events: Events, n: int, seed: int) -> Events:
    """A seeded uniform subset of `n` events (all of them when there are fewer)."""
    if n >= len(events):
        return events
    keep = np.sort(np.random.default_rng(seed).choice(len(events), size=n, replace=False))
    return Events(events.x[keep], events.y[keep], events.t[keep], events.p[keep], events.sensor_size,
                  source="thinned")


def _timed(fn, repeats: int, *, warm_start: bool = False) -> tuple[Any, dict[str, float | None]]:
    """`fn`'s first call, its warm-cache start (with `warm_start` and the persistent compilation
    cache on: the call after `forget_programs`, as a new process would run it, and how many
    programs the cache served and compiled in it; else None) and its steady state (median of
    `repeats` after a warm-up), s."""
    from ._compile import forget_programs, persistent_cache_events, persistent_cache_on

    start = time.perf_counter()
    out = fn()
    first = time.perf_counter() - start
    warm, served = None, None
    if warm_start and persistent_cache_on():
        forget_programs()
        with persistent_cache_events() as served:
            start = time.perf_counter()
            fn()
            warm = time.perf_counter() - start
    fn()  # warm-up: caches and allocator settle
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    steady = float(np.median(times))
    return out, {"first_call_s": first, "compile_s": max(first - steady, 0.0), "warm_start_s": warm,
                 "warm_start_cache": served, "steady_s": steady}


def eventcv_windows(events: Events, window_times: np.ndarray,
                    window_length: float) -> tuple[np.ndarray, np.ndarray]:
    """eventcv's translation model (variance objective) on each window: the events within
    `window_length / 2` s of each centre in `window_times` `[N]` s, sliced and converted to an
    eventcv stream (time in us from the window's start). Returns `[N, 2]` px/s, the content
    velocity in our convention. Raises ImportError without eventcv."""
    import eventcv

    v, improvement = np.zeros((len(window_times), 2)), np.zeros(len(window_times))
    half = 0.5 * window_length
    for i, tc in enumerate(window_times):
        lo, hi = np.searchsorted(events.t, [tc - half, tc + half])
        us = np.round((events.t[lo:hi] - (tc - half)) * 1e6).astype(np.int64)
        arr = np.stack([events.x[lo:hi], events.y[lo:hi], us, events.p[lo:hi] > 0], 1)
        stream = eventcv.from_numpy(arr, sensor_size=events.sensor_size, time_unit="us")
        r = stream.contrast_maximise(model="translation", objective="variance")
        v[i], improvement[i] = r["params"][:2], r["improvement"]
    return v, improvement


def _median_error(v: np.ndarray, truth: np.ndarray) -> float:
    return float(np.median(np.linalg.norm(v - truth, axis=1) / np.linalg.norm(truth, axis=1)))


def _provenance() -> dict:
    """The git commit and whether the tree was clean (when run from a checkout), and the load."""
    import pathlib
    import subprocess

    here = pathlib.Path(__file__).resolve().parent
    try:
        def git(*args):
            return subprocess.run(["git", *args], capture_output=True, text=True, cwd=here).stdout.strip()

        commit, dirty = git("rev-parse", "--short", "HEAD"), git("status", "--porcelain")
    except OSError:
        commit, dirty = "", ""
    return {"commit": commit or None, "clean": (not dirty) if commit else None,
            "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


def run_bench(
    *,
    event_counts=(100_000, 250_000),
    image: str = "camera",
    pattern: str = "spiral",
    sensor_size: tuple[int, int] = (346, 260),
    blur_length: float = 40.0,
    n_windows: int = 8,
    deconv: AbstractDeconvolver | str = "cho",
    repeats: int = 5,
    peers: bool = True,
    seed: int = 0,
) -> dict:
    """Measure accuracy and speed per event count; returns a JSON-ready dict.

    `deconv`: the deconvolution method (an `AbstractDeconvolver`, or a name of the CLI's
    `--deconv`); the report names it (`"deconv": "cho"`, ...).
    """
    method = as_method(deconv, where="bench")
    # at 0.1 contrast threshold the default scene has a few million events to thin from
    sim = simulate(image, pattern, sensor_size=sensor_size, blur_length=blur_length,
                   contrast_threshold=0.1, seed=seed)
    config = KernelConfig(n_windows=n_windows)
    rows = []
    for n in event_counts:
        events = _thin(sim.events, int(n), seed)
        est, t_est = _timed(lambda: estimate_kernel(events, sim.t_begin, sim.t_end, config=config), repeats,
                            warm_start=True)
        truth = sim.velocity(est.window_times)
        error = np.linalg.norm(est.velocities - truth, axis=1) / np.linalg.norm(truth, axis=1)
        image_out, t_dec = _timed(
            lambda: np.asarray(deconvolve(sim.blurred, est.kernel, method=method)), repeats, warm_start=True)
        row = {
            "events": len(events),
            "velocity_error_median": float(np.median(error)),
            # the per-window solves alone, before the trajectory fit (what eventcv's figure compares to)
            "velocity_error_windows_median": _median_error(np.asarray(est.window_velocities), truth),
            "psnr_input_db": psnr(sim.sharp, sim.blurred),
            "psnr_output_db": psnr(sim.sharp, image_out),
            "kernel_estimation": t_est,
            "deconvolution": t_dec,
            "frames_per_s": 1.0 / (t_est["steady_s"] + t_dec["steady_s"]),
        }
        if peers:
            try:
                (v, improvement), t_peer = _timed(lambda: eventcv_windows(events, est.window_times, est.window_length),
                                   repeats)
            except ImportError:
                pass
            else:
                row["eventcv"] = {"velocity_error_median": _median_error(v, truth), **t_peer,
                                  "windows_without_motion": int(np.sum(improvement <= 1.0)),
                                  "windows": len(est.window_times), "window_length_s": float(est.window_length)}
                row["eventcv_over_ours"] = t_peer["steady_s"] / t_est["steady_s"]
        rows.append(row)
    import jax

    from .pipeline import versions

    return {
        **_provenance(),
        "scene": {"image": image, "pattern": pattern, "sensor_size": list(sensor_size),
                  "blur_length_px": blur_length, "simulated_events": len(sim.events)},
        "n_windows": n_windows,
        "deconv": method.name,
        "repeats": repeats,
        "peers": peers,
        "machine": {"cpus": os.cpu_count(), "jax_backend": jax.default_backend(),
                    "devices": len(jax.devices())},
        "rows": rows,
        "versions": versions(),
    }


def format_bench(result: dict) -> str:
    """A plain-text table of `run_bench`'s result."""
    s = result["scene"]
    lines = [
        f"scene: {s['image']}, {s['pattern']} path, {s['sensor_size'][0]}x{s['sensor_size'][1]}, "
        f"{s['blur_length_px']:g} px blur; N = {result['n_windows']} windows, {result['deconv']} "
        f"deconvolution; steady state = median of {result['repeats']}",
        f"{'events':>9} {'vel. err':>8} {'PSNR in/out dB':>15} {'kernel ms':>10} {'compile s':>9} {'warm s':>6} "
        f"{'deconv ms':>10} {'compile s':>9} {'warm s':>6} {'frames/s':>8} {'eventcv ms':>10} {'its err':>8} "
        f"{'eventcv/ours':>12}",
    ]
    def warm(t):
        return f"{t['warm_start_s']:>6.2f}" if t.get("warm_start_s") is not None else f"{'n/a':>6}"

    for r in result["rows"]:
        ke, dc = r["kernel_estimation"], r["deconvolution"]
        ratio = f"{r['eventcv_over_ours']:.1f}x" if "eventcv_over_ours" in r else "n/a"
        peer = r.get("eventcv")
        peer_ms = f"{1e3 * peer['steady_s']:>10.0f}" if peer else f"{'n/a':>10}"
        peer_err = f"{100 * peer['velocity_error_median']:>7.2f}%" if peer else f"{'n/a':>8}"
        lines.append(
            f"{r['events']:>9,} {100 * r['velocity_error_median']:>7.2f}% "
            f"{r['psnr_input_db']:>7.2f}/{r['psnr_output_db']:<7.2f} {1e3 * ke['steady_s']:>10.0f} "
            f"{ke['compile_s']:>9.1f} {warm(ke)} {1e3 * dc['steady_s']:>10.0f} {dc['compile_s']:>9.1f} {warm(dc)} "
            f"{r['frames_per_s']:>8.2f} {peer_ms} {peer_err} {ratio:>12}"
        )
    if any("eventcv" in r for r in result["rows"]):
        lines.append("eventcv: the same events and windows, warmed up, median of the same repeats; "
                     "slicing and conversion inside both timers; windows where it found no motion: "
                     + ", ".join(f"{r['eventcv']['windows_without_motion']} of {r['eventcv']['windows']}"
                                 for r in result["rows"] if "eventcv" in r))
    elif result.get("peers", True):
        lines.append("eventcv is not installed (pip install eventcv) : no peer ratio")
    else:
        lines.append("eventcv not run (--no-peers)")
    lines.append("compile s: the first call over the steady state; warm s: the first call of a new process "
                 "whose persistent cache holds the programs (n/a: the cache is off)")
    return "\n".join(lines)
