"""Frames per second of batched kernel estimation and deconvolution on 1, 2 and 4 devices.

One command (from the repository root):

    python benchmarks/devices.py            # 16 frames, 3 repeats
    python benchmarks/devices.py --quick    # 8 frames, 2 repeats

Inputs: 16 simulated 346x260 frames (sources camera, coffee, brick; circle, wave, spiral and line
paths of 20 to 45 px; grey frames), each thinned (seeded, uniformly) to between 100 k and 250 k events, so
their own window buckets differ. Every device count runs in its own subprocess with
`XLA_FLAGS=--xla_force_host_platform_device_count=D` (set before jax is imported) on the same
saved inputs. Per device count: accuracy first (median per-window velocity error against the
simulator's truth, kernel NCC), then the first call (compile included) apart from the steady
state (median of repeats after that warm-up, `block_until_ready` inside the functions), for

- `estimate_kernels(items, batch_size=16, min_length=L)` (one program for the frames);
- `deconvolve_batch(frames, kernels, batch_size=16)` (Cho defaults, noise-adaptive): one
  sharded program with D > 1; with D = 1 both the default loop and `vmap=True`.

With D = 1 it also times the per-frame loop of `estimate_kernel`, each frame at its own bucket
(one compile per distinct bucket) and each padded to the batch's length (`min_length=L`, one
compile: what `deblur_recording` does on one device).

Forced host devices share the machine's cores (2 here): expect no speed-up beyond 2 devices, and
on a loaded machine none at all. Writes `benchmarks/results/devices.json` and `devices.md` (`devices_quick.*` with --quick).
"""

import argparse
import datetime
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402  (benchmarks/: the record every results file carries)

HERE = pathlib.Path(__file__).resolve().parent
RESULTS = HERE / "results"
SENSOR = (346, 260)
SCENES = [(src, pat, bl) for src in ("camera", "coffee", "brick")
          for pat, bl in (("circle", 30.0), ("wave", 40.0), ("spiral", 30.0), ("line", 25.0),
                          ("circle", 45.0), ("spiral", 20.0))][:16]


def _load() -> float:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def make_inputs(path: pathlib.Path, n_frames: int) -> None:
    """Simulate, thin and save the frames (events, blurred frames, true velocities)."""
    from jaxdeblur import simulate
    from jaxdeblur import KernelConfig
    from jaxdeblur._windows import window_times

    cfg = KernelConfig()
    rng = np.random.default_rng(0)
    targets = rng.permutation(np.linspace(100_000, 250_000, n_frames).astype(int))
    out = {}
    for i, (src, pat, bl) in enumerate(SCENES[:n_frames]):
        sim = simulate(src, pat, sensor_size=SENSOR, blur_length=bl, seed=i)
        e = sim.events
        keep = np.sort(np.random.default_rng(i).choice(len(e), size=min(targets[i], len(e)), replace=False))
        times = window_times(sim.t_begin, sim.t_end, cfg.n_windows)
        # One frame shape for the batch: colour sources (coffee) deconvolve as grey.
        grey = sim.blurred.mean(axis=-1) if sim.blurred.ndim == 3 else sim.blurred
        grey = grey.astype(np.float32)
        for k, v in (("x", e.x[keep]), ("y", e.y[keep]), ("t", e.t[keep]), ("p", e.p[keep]),
                     ("blurred", grey), ("kernel", sim.kernel),
                     ("truth", sim.velocity(times)), ("exposure", np.array([sim.t_begin, sim.t_end]))):
            out[f"{i}_{k}"] = v
        print(f"  frame {i}: {src} {pat} {bl:g} px, {len(keep)} events", flush=True)
    np.savez(path, n=n_frames, **out)


def worker(path: str, repeats: int) -> dict:
    """One device count (XLA_FLAGS set by the parent): accuracy, compile, steady state."""
    import jax

    from jaxdeblur import Events, kernel_ncc
    from jaxdeblur import _batch
    from jaxdeblur._estimate import KernelConfig, estimate_kernel, prepare_exposure

    z = np.load(path)
    n = int(z["n"])
    items, frames, truths, true_kernels = [], [], [], []
    for i in range(n):
        ev = Events(z[f"{i}_x"], z[f"{i}_y"], z[f"{i}_t"], z[f"{i}_p"], SENSOR)
        t0, t1 = z[f"{i}_exposure"]
        items.append((ev, float(t0), float(t1)))
        frames.append(z[f"{i}_blurred"])
        truths.append(z[f"{i}_truth"])
        true_kernels.append(z[f"{i}_kernel"])
    cfg = KernelConfig()
    devices = jax.devices()
    own = [prepare_exposure(*it, cfg).windows.length for it in items]
    length = max(own)
    out = {"devices": len(devices), "frames": n, "own_buckets": own, "batch_length": length,
           "load_start": _load()}

    def err(ests):
        e = [np.median(np.linalg.norm(est.velocities - tr, axis=1) / np.linalg.norm(tr, axis=1))
             for est, tr in zip(ests, truths)]
        return float(np.median(e)), [float(v) for v in e]

    def timed(fn):
        t = time.perf_counter()
        res = fn()
        first = time.perf_counter() - t
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
        return res, first, float(np.median(ts)), ts

    est_fn = lambda: _batch.estimate_kernels(items, config=cfg, batch_size=n, min_length=length)  # noqa: E731
    ests, first, steady, ts = timed(est_fn)
    med, per = err(ests)
    out["estimate"] = {
        "velocity_error_median": med, "velocity_error_per_frame": per,
        "kernel_ncc_median": float(np.median([kernel_ncc(e.kernel, k) for e, k in zip(ests, true_kernels)])),
        "first_call_s": first, "compile_s": first - steady, "steady_s": steady, "repeats_s": ts,
        "frames_per_s": n / steady, "traces": _batch.num_traces(),
    }
    kernels = [e.kernel for e in ests]
    if len(devices) == 1:
        loop = lambda: [estimate_kernel(*it, config=cfg) for it in items]  # noqa: E731
        ests1, first1, steady1, ts1 = timed(loop)
        med1, per1 = err(ests1)
        out["estimate_loop"] = {
            "velocity_error_median": med1, "velocity_error_per_frame": per1,
            "first_call_s": first1, "compile_s": first1 - steady1, "steady_s": steady1,
            "repeats_s": ts1, "frames_per_s": n / steady1, "distinct_buckets": len(set(own)),
            "max_velocity_difference_batched_px_per_s": float(max(
                np.abs(a.velocities - b.velocities).max() for a, b in zip(ests, ests1))),
            "frames_identical_to_batched": int(sum(
                np.array_equal(a.velocities, b.velocities) for a, b in zip(ests, ests1))),
            "frames_at_batch_length": int(sum(o == length for o in own)),
        }
        # The loop as `deblur_recording` runs it: every frame padded to the recording's longest
        # window length (one compile), against each at its own bucket above.
        padded = lambda: [estimate_kernel(*it, config=cfg, min_length=length) for it in items]  # noqa: E731
        ests4, first4, steady4, ts4 = timed(padded)
        out["estimate_loop_padded"] = {
            "velocity_error_median": err(ests4)[0],
            "first_call_s": first4, "compile_s": first4 - steady4, "steady_s": steady4,
            "repeats_s": ts4, "frames_per_s": n / steady4,
            "frames_identical_to_loop": int(sum(
                np.array_equal(a.velocities, b.velocities) for a, b in zip(ests1, ests4))),
        }
        # Padding apart from vmap: the frames that share the most common bucket, batched at
        # that bucket (identical results expected) against the loop over the same frames.
        common = max(set(own), key=own.count)
        sub = [it for it, o in zip(items, own) if o == common]
        same = lambda: _batch.estimate_kernels(sub, config=cfg, batch_size=len(sub))  # noqa: E731
        loop_same = lambda: [estimate_kernel(*it, config=cfg) for it in sub]  # noqa: E731
        ests2, first2, steady2, ts2 = timed(same)
        ests3, first3, steady3, ts3 = timed(loop_same)
        out["same_bucket"] = {
            "bucket": common, "frames": len(sub),
            "batched": {"first_call_s": first2, "compile_s": first2 - steady2, "steady_s": steady2,
                        "repeats_s": ts2, "frames_per_s": len(sub) / steady2},
            "loop": {"first_call_s": first3, "steady_s": steady3, "repeats_s": ts3,
                     "frames_per_s": len(sub) / steady3},
            "max_velocity_difference_px_per_s": float(max(
                np.abs(a.velocities - b.velocities).max() for a, b in zip(ests2, ests3))),
        }
        variants = {"deconvolve_loop": False, "deconvolve_vmap": True}
    else:
        variants = {"deconvolve_sharded": None}
    for name, vm in variants.items():
        fn = lambda: _batch.deconvolve_batch(frames, kernels, batch_size=n, vmap=vm)  # noqa: E731
        _, first, steady, ts = timed(fn)
        out[name] = {"first_call_s": first, "compile_s": first - steady, "steady_s": steady,
                     "repeats_s": ts, "frames_per_s": n / steady}
    out["load_end"] = _load()
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--worker", nargs=2, metavar=("INPUTS", "REPEATS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    _common.record_on_exit()  # the command, commit, tree, versions and load in every results file
    if args.worker:
        print("RESULT " + json.dumps(worker(args.worker[0], int(args.worker[1]))))
        return
    n, repeats = (8, 2) if args.quick else (16, 3)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        inputs = pathlib.Path(tmp) / "inputs.npz"
        print(f"simulating {n} frames", flush=True)
        make_inputs(inputs, n)
        for d in (1, 2, 4):
            env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={d}",
                       JAX_PLATFORMS="cpu")
            print(f"{d} device(s)", flush=True)
            p = subprocess.run([sys.executable, __file__, "--worker", str(inputs), str(repeats)],
                               env=env, capture_output=True, text=True)
            if p.returncode:
                sys.exit(f"worker with {d} devices failed:\n{p.stderr[-4000:]}")
            line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")][-1]
            runs.append(json.loads(line[len("RESULT "):]))
            print(json.dumps(runs[-1], indent=1)[:2000], flush=True)
    cmd = "python benchmarks/devices.py" + (" --quick" if args.quick else "")
    from jaxdeblur.pipeline import versions

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=HERE).stdout.strip()
    result = {"command": cmd, "date": datetime.datetime.now(datetime.timezone.utc).isoformat(),
              "commit": commit, "versions": versions(), "cpu_count": os.cpu_count(),
              "sensor": SENSOR, "frames": n, "repeats": repeats, "runs": runs}
    RESULTS.mkdir(exist_ok=True)
    stem = "devices_quick" if args.quick else "devices"  # a quick run keeps the full results
    (RESULTS / f"{stem}.json").write_text(json.dumps(result, indent=2) + "\n")
    (RESULTS / f"{stem}.md").write_text(table(result))
    print(table(result))


def table(r: dict) -> str:
    lines = [
        "# Batched frames on 1, 2, 4 forced host devices",
        "",
        f"Command: `{r['command']}` ({r['date'][:16]} UTC, commit {r['commit']}, {r['cpu_count']} CPU cores, "
        f"{r['frames']} frames of {r['sensor'][0]}x{r['sensor'][1]}, 100-250 k events each, "
        f"median of {r['repeats']} steady repeats after a warm-up call).",
        "",
        "Forced host devices share the same cores: no speed-up is possible beyond the core count,",
        "and the load average (other processes on the machine) is given per run.",
        "",
        "| devices | what | frames/s | steady s | compile s | velocity error | load |",
        "|---|---|---|---|---|---|---|",
    ]
    for run in r["runs"]:
        d = run["devices"]
        load = f"{run['load_start']:.1f}-{run['load_end']:.1f}"
        for key, label in (("estimate", "estimate_kernels (batched)"),
                           ("estimate_loop", "estimate_kernel loop, each frame at its own bucket"),
                           ("estimate_loop_padded", "estimate_kernel loop, padded to the batch length"),
                           ("deconvolve_loop", "deconvolve_batch, loop (default on 1 device)"),
                           ("deconvolve_vmap", "deconvolve_batch, vmap"),
                           ("deconvolve_sharded", "deconvolve_batch, sharded")):
            if key not in run:
                continue
            m = run[key]
            e = f"{100 * m['velocity_error_median']:.2f} %" if "velocity_error_median" in m else ""
            lines.append(f"| {d} | {label} | {m['frames_per_s']:.2f} | {m['steady_s']:.2f} | "
                         f"{m['compile_s']:.1f} | {e} | {load} |")
    one = r["runs"][0]
    if "estimate_loop" in one:
        lp = one["estimate_loop"]
        lines += [
            "",
            f"Buckets of the frames on their own: {sorted(set(one['own_buckets']))} (the batch pads to "
            f"{one['batch_length']}); the per-frame loop compiled once per distinct bucket "
            f"({lp['distinct_buckets']}), the batch once. Batched vs per-frame estimates: "
            f"{lp['frames_identical_to_batched']} of {r['frames']} frames identical "
            f"({lp['frames_at_batch_length']} have the batch's length on their own); largest velocity "
            f"difference {lp['max_velocity_difference_batched_px_per_s']:.1f} px/s, from the jitter and "
            "the strided subsets that depend on the padded length (see `jaxdeblur/_batch.py`).",
        ]
    if "estimate_loop_padded" in one:
        lp = one["estimate_loop_padded"]
        lines += [
            "",
            f"The loop with every frame padded to {one['batch_length']} (`min_length`, what "
            f"`deblur_recording` does: one compile per recording): {lp['frames_identical_to_loop']} of "
            f"{r['frames']} frames identical to the loop at their own buckets.",
        ]
    if "same_bucket" in one:
        sb = one["same_bucket"]
        lines += [
            "",
            f"Same bucket, 1 device: the {sb['frames']} frames whose own bucket is {sb['bucket']}, "
            f"batched at it: {sb['batched']['frames_per_s']:.2f} frames/s (steady "
            f"{sb['batched']['steady_s']:.2f} s, compile {sb['batched']['compile_s']:.1f} s) against "
            f"{sb['loop']['frames_per_s']:.2f} frames/s for the loop (steady {sb['loop']['steady_s']:.2f} s); "
            f"largest velocity difference {sb['max_velocity_difference_px_per_s']:.2g} px/s.",
        ]
    lines += ["", "compile s = first call minus the steady median (negative: the machine's load "
              "changed between the calls)."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
