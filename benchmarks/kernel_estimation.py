"""Kernel-estimation speed and accuracy: jaxdeblur against eventcv and a plain numpy/SciPy CMax.

One command (from the repository root):

    python benchmarks/kernel_estimation.py            # full run
    python benchmarks/kernel_estimation.py --quick    # fewer rows, fewer repeats

Scene: the simulator's spiral (the hardest path: turning and accelerating), "camera" source,
320x240, 40 px blur; events thinned (seeded, uniformly) to each event count. Every row prints
its median per-window velocity error beside its time, against the simulator's true velocity at
the window centres. Peers run in the same process on the same events and the same windows (jaxdeblur's centres
and length): eventcv's `contrast_maximise(model="translation")` looped over the windows, and
`benchmarks/numpy_cmax.py`. Every method is timed the same way: a first call, a warm-up call,
then the median of `repeats`; slicing the exposure into windows and converting the events are
inside every timer (jaxdeblur's own windowing; the peers' `searchsorted` and conversion per
window); jaxdeblur's time also holds its trajectory fit and kernel, which the peers do not do.
Each peer's velocity error is beside jaxdeblur's, on the same truth (jaxdeblur's both after
its trajectory fit and from its per-window solves alone).

Writes `benchmarks/results/kernel_estimation.json` and `kernel_estimation_table.md`.
"""

import argparse
import datetime
import json
import os
import pathlib
import platform
import subprocess
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import jax.random as jr  # noqa: E402

import _common  # noqa: E402
import numpy_cmax  # noqa: E402
from jaxdeblur import Events, KernelConfig, compiler_options, estimate_kernel, kernel_ncc, simulate  # noqa: E402
from jaxdeblur._bench import eventcv_windows  # noqa: E402  (documented internal: the peer's loop)
# The profile's single-objective timings need the jitted core's pieces, not yet public:
from jaxdeblur import _contrast as C  # noqa: E402
from jaxdeblur._windows import make_windows  # noqa: E402


def _load():
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def thin(events: Events, keep_fraction: float, seed: int) -> Events:
    rng = np.random.default_rng(seed)
    k = rng.random(len(events)) < keep_fraction
    return Events(events.x[k], events.y[k], events.t[k], events.p[k], events.sensor_size,
                  source="thinned")


def velocity_error(v, sim, times) -> float:
    truth = sim.velocity(times)
    return float(np.median(np.linalg.norm(v - truth, axis=1) / np.linalg.norm(truth, axis=1)))


def time_jaxdeblur(events, sim, config, repeats):
    t0 = time.perf_counter()
    est = estimate_kernel(events, sim.t_begin, sim.t_end, config=config)
    first = time.perf_counter() - t0
    estimate_kernel(events, sim.t_begin, sim.t_end, config=config)  # warm-up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        est = estimate_kernel(events, sim.t_begin, sim.t_end, config=config)
        ts.append(time.perf_counter() - t0)
    ts = np.array(ts)
    return est, {
        "first_call_s": first,
        "compile_s": max(first - float(np.median(ts)), 0.0),
        "steady_median_s": float(np.median(ts)),
        "steady_min_s": float(ts.min()),
        "steady_iqr_s": float(np.subtract(*np.percentile(ts, [75, 25]))),
        "repeats": int(repeats),
    }


def window_slices(events, est):
    half = 0.5 * est.window_length
    for tc in est.window_times:
        lo, hi = np.searchsorted(events.t, [tc - half, tc + half])
        yield tc, lo, hi


def timed_peer(fn, repeats):
    """`(result, timing)`: first call, warm-up, median of `repeats`, as `time_jaxdeblur`."""
    t0 = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t0
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return out, {"first_call_s": first, "steady_median_s": float(np.median(ts)),
                 "steady_min_s": float(np.min(ts)), "repeats": int(repeats)}


def run_eventcv(events, est):
    return eventcv_windows(events, est.window_times, est.window_length)[0]


def run_numpy(events, est):
    v = np.zeros((len(est.window_times), 2))
    for i, (tc, lo, hi) in enumerate(window_slices(events, est)):
        win = numpy_cmax.Window(
            events.x[lo:hi].astype(np.float64), events.y[lo:hi].astype(np.float64),
            events.t[lo:hi], events.p[lo:hi], tc, est.window_length, events.sensor_size,
            max_disp=24.0, seed=i,
        )
        v[i], _ = numpy_cmax.cmax_window(win, max_disp=24.0)
    return v


def profile(events, sim, config, repeats):
    """Where the time goes: the full estimator with stages switched off, and single
    evaluations of the objective on the windows."""
    rows = {}
    variants = {
        "full": {},
        "no consistency pass": {"consistency": False},
        "no full-resolution refinement": {"refine_steps": 0},
        "start + 1 solver step": {"max_steps": 1, "refine_steps": 0, "consistency": False},
        "single full-resolution solve": {"solve_scale": 1},
    }
    fields = {k: getattr(config, k) for k in ("n_windows", "max_events")}
    for name, kw in variants.items():
        cfg = KernelConfig(**fields, **kw)
        est, t = time_jaxdeblur(events, sim, cfg, repeats)
        rows[name] = {**t, "median_steps": float(np.median(est.steps)),
                      "velocity_error": velocity_error(est.velocities, sim, est.window_times)}
    win, info = make_windows(events, sim.t_begin, sim.t_end, n_windows=config.n_windows,
                             window_length=float(config.window_length),
                             round_down=config.round_down)
    x, y, s, p = (jnp.asarray(a) for a in (win.x, win.y, win.s, win.p))
    x = x + jr.uniform(jr.PRNGKey(0), x.shape, jnp.float32, -0.5, 0.5)
    u = jnp.ones((x.shape[0], 2), jnp.float32)
    micro = {}
    for scale in (1, 2):
        cv = C.make_canvas(events.sensor_size, margin=12.0 + 3 * scale, scale=scale)

        def loss(uu, a, b, c, d, cv=cv):
            return C.loss(uu, a, b, c, d, 1.0, cv, radius=3)

        for what, fn in (("value", jax.vmap(loss)), ("value+gradient",
                                                      jax.vmap(jax.value_and_grad(loss)))):
            f = jax.jit(fn, compiler_options=compiler_options())
            jax.block_until_ready(f(u, x, y, s, p))
            ts = []
            for _ in range(max(repeats, 5)):
                t0 = time.perf_counter()
                jax.block_until_ready(f(u, x, y, s, p))
                ts.append(time.perf_counter() - t0)
            micro[f"{what}, canvas 1/{scale}, all windows"] = float(np.median(ts))
    micro["padded window length"] = int(win.length)
    rows["objective evaluations (s)"] = micro
    return rows


def metadata():
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                cwd=HERE).stdout.strip()
    except OSError:
        commit = "unknown"
    cpu = "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import eventcv
    import optimistix

    return {
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "commit": commit,
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "optimistix": optimistix.__version__,
        "eventcv": getattr(eventcv, "__version__", "unknown"),
        "numpy": np.__version__,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "devices": [str(d) for d in jax.devices()],
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer rows and repeats")
    ap.add_argument("--out", default=str(HERE / "results" / "kernel_estimation"))
    ap.add_argument("--repeats", type=int, default=None)
    args = ap.parse_args()
    repeats = args.repeats or (3 if args.quick else 5)
    out = {"record": _common.record(), "metadata": metadata(), "command": " ".join(["python"] + sys.argv),
           "load_average_start": _load(), "rows": [], "peers": [], "profile": {}}

    sim = simulate("camera", "spiral", blur_length=40.0, contrast_threshold=(0.1, 0.1), seed=0)
    n_full = len(sim.events.time_slice(sim.t_begin, sim.t_end))
    print(f"scene: spiral, {n_full} events in the exposure", flush=True)
    counts = [50_000, 250_000, 1_000_000] if args.quick else [
        50_000, 100_000, 250_000, 500_000, 1_000_000, 2_000_000]
    counts = [c for c in counts if c <= n_full] or [n_full]
    scenes = {c: thin(sim.events, c / n_full, seed=c) for c in counts}
    grid = [(8, c) for c in counts] + [(n, 250_000) for n in ((4, 16) if args.quick
                                                              else (4, 16, 32))]
    for n_windows, count in grid:
        if count not in scenes:
            continue
        ev = scenes[count]
        n_exp = len(ev.time_slice(sim.t_begin, sim.t_end))
        cfg = KernelConfig(n_windows=n_windows)
        est, t = time_jaxdeblur(ev, sim, cfg, repeats)
        row = {
            "method": "jaxdeblur", "n_windows": n_windows, "events": n_exp, **t,
            "windows_per_s": n_windows / t["steady_median_s"],
            "events_per_s": n_exp / t["steady_median_s"],
            "velocity_error": velocity_error(est.velocities, sim, est.window_times),
            "velocity_error_raw_windows": velocity_error(est.window_velocities, sim,
                                                         est.window_times),
            "kernel_ncc": kernel_ncc(est.kernel, sim.kernel),
            "median_steps": float(np.median(est.steps)),
            "results": sorted(set(est.result_names)),
        }
        out["rows"].append(row)
        print(f"jaxdeblur N={n_windows:2d} events={n_exp:8d}  steady {t['steady_median_s']*1e3:7.1f} ms"
              f" (compile {t['compile_s']:.1f} s)  err {100*row['velocity_error']:.2f} %"
              f"  NCC {row['kernel_ncc']:.3f}", flush=True)

    # Peers on the same windows.
    peer_rows = [(8, 250_000)] if args.quick else [(8, 100_000), (8, 250_000), (4, 250_000)]
    for n_windows, count in peer_rows:
        if count not in scenes:
            continue
        ev = scenes[count]
        n_exp = len(ev.time_slice(sim.t_begin, sim.t_end))
        cfg = KernelConfig(n_windows=n_windows)
        for name, fn in (("eventcv", run_eventcv), ("numpy/SciPy", run_numpy)):
            # jaxdeblur is timed again right before each peer: on a shared machine the load
            # drifts, and the ratio should compare the two under the same load.
            est, mine = time_jaxdeblur(ev, sim, cfg, repeats)
            mine_err = velocity_error(est.velocities, sim, est.window_times)
            v, t_peer = timed_peer(lambda fn=fn: fn(ev, est), repeats)
            dt = t_peer["steady_median_s"]
            err = velocity_error(v, sim, est.window_times)
            peer = {"method": name, "n_windows": n_windows, "events": n_exp, "time_s": dt,
                    "timing": t_peer,
                    "velocity_error": err, "jaxdeblur_steady_s": mine["steady_median_s"],
                    "jaxdeblur_velocity_error": mine_err,
                    "jaxdeblur_velocity_error_raw_windows": velocity_error(
                        est.window_velocities, sim, est.window_times),
                    "ratio_to_jaxdeblur": dt / mine["steady_median_s"],
                    "load_average": _load()}
            out["peers"].append(peer)
            print(f"{name:11s} N={n_windows:2d} events={n_exp:8d}  {dt*1e3:9.1f} ms  err {100*err:.2f} %"
                  f"  ({peer['ratio_to_jaxdeblur']:.1f}x jaxdeblur's time)", flush=True)

    if 250_000 in scenes:
        out["profile"] = profile(scenes[250_000], sim, KernelConfig(n_windows=8), repeats)
        for k, v in out["profile"].items():
            print("profile", k, json.dumps(v), flush=True)
    out["load_average_end"] = _load()

    if args.quick and args.out == ap.get_default("out"):
        args.out += "_quick"  # a quick run keeps the full results
    path = pathlib.Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.with_suffix(".json").write_text(json.dumps(out, indent=1))
    write_table(out, path.with_name(path.name + "_table.md"))
    print("wrote", path.with_suffix(".json"), flush=True)


def write_table(out, path):
    m = out["metadata"]
    lines = [
        "# Kernel estimation benchmark (generated)",
        "",
        *_common.record_lines(out["record"]),
        "",
        f"Commit {m['commit'][:10]}, {m['cpu']}, {m['cpu_count']} CPUs, jax {m['jax']}, "
        f"optimistix {m['optimistix']}, eventcv {m['eventcv']}; load average "
        f"{out['load_average_start']:.1f} at start, {out['load_average_end']:.1f} at end "
        "(a shared machine: the times are noisy).",
        "",
        "## jaxdeblur (simulated spiral, 320x240, 40 px blur)",
        "",
        "| N | events | steady (ms, median) | min (ms) | compile (s) | windows/s | events/s |"
        " median steps | velocity error | raw window error | kernel NCC |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in out["rows"]:
        lines.append(
            f"| {r['n_windows']} | {r['events']:,} | {r['steady_median_s']*1e3:.0f} | "
            f"{r['steady_min_s']*1e3:.0f} | {r['compile_s']:.1f} | {r['windows_per_s']:.1f} | "
            f"{r['events_per_s']/1e6:.2f} M | {r['median_steps']:.0f} | "
            f"{100*r['velocity_error']:.2f} % | {100*r['velocity_error_raw_windows']:.2f} % | "
            f"{r['kernel_ncc']:.3f} |")
    lines += ["", "## Peers on the same windows, same run", "",
              "Same events, same windows; each timed as jaxdeblur is (warm-up, median of the repeats).",
              "",
              "| method | N | events | time per frame (ms) | velocity error | jaxdeblur (ms) |"
              " jaxdeblur error | jaxdeblur per-window error | time / jaxdeblur's |",
              "|---|---|---|---|---|---|---|---|---|"]
    for p in out["peers"]:
        lines.append(
            f"| {p['method']} | {p['n_windows']} | {p['events']:,} | {p['time_s']*1e3:.0f} | "
            f"{100*p['velocity_error']:.2f} % | {p['jaxdeblur_steady_s']*1e3:.0f} | "
            f"{100*p['jaxdeblur_velocity_error']:.2f} % | "
            f"{100*p.get('jaxdeblur_velocity_error_raw_windows', float('nan')):.2f} % | "
            f"{p['ratio_to_jaxdeblur']:.1f}x |")
    if out["profile"]:
        lines += ["", "## Profile (N = 8, 250k events)", "",
                  "| variant | steady (ms) | median steps | velocity error |", "|---|---|---|---|"]
        for k, v in out["profile"].items():
            if "steady_median_s" in v:
                lines.append(f"| {k} | {v['steady_median_s']*1e3:.0f} | {v['median_steps']:.0f} |"
                             f" {100*v['velocity_error']:.2f} % |")
        micro = out["profile"].get("objective evaluations (s)", {})
        lines += ["", "| one evaluation, all windows vmapped | ms |", "|---|---|"]
        for k, v in micro.items():
            lines.append(f"| {k} | {v*1e3:.1f} |" if isinstance(v, float) else f"| {k} | {v} |")
    path.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
