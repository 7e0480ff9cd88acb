"""Where cold compilation goes: the estimator's stages and the deconvolution methods, each
compiled from nothing in its own process.

    python benchmarks/compile_profile.py

One 346x260 scene (scikit-image camera, circle path, 40 px of blur, events thinned to 250 k) is
simulated once and saved; then each variant runs in a fresh Python process with the persistent
compilation cache off: `estimate_kernel` (or `deconvolve` on the blurred frame with the true
kernel) is called once. JAX's own monitoring events split the first call's time into tracing
(Python: building the jaxpr), lowering (jaxpr to StableHLO) and XLA's backend compile, summed
over every program the call compiles. The estimator variants switch stages off one at a time,
so the difference to the default is what that stage adds to the compile (its results differ:
this is a profile, not a setting); the joint trajectory route's row is what its spline fit
adds.

Writes `benchmarks/results/compile_profile.json` and `.md`.
"""

import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402
import heldout  # noqa: E402

import jaxdeblur as jd  # noqa: E402

EVENTS = 250_000
ESTIMATOR = {  # name -> KernelConfig settings
    "default": {},
    "no consistency pass": {"consistency": False},
    "no refinement": {"refine_steps": 0},
    "one full-resolution solve": {"solve_scale": 1},
    "one solve, no consistency pass": {"solve_scale": 1, "consistency": False},
    "joint trajectory route": {"trajectory": "joint"},
}
DECONVOLUTION = {"cho": "jd.Cho()", "cho fast": "jd.Cho.fast()", "wiener": "jd.Wiener()"}

CHILD = r"""
import collections, json, sys, time
import jax.monitoring as mon
totals = collections.Counter()
mon.register_event_duration_secs_listener(lambda e, d, **k: totals.__setitem__(e, totals[e] + d))
import numpy as np
import jaxdeblur as jd
d = np.load(sys.argv[1])
kind, setting = sys.argv[2], sys.argv[3]
start = time.perf_counter()
if kind == "estimator":
    ev = jd.Events(d["x"], d["y"], d["t"], d["p"], tuple(int(v) for v in d["sensor"]))
    jd.estimate_kernel(ev, float(d["t0"]), float(d["t1"]), config=jd.KernelConfig(**json.loads(setting)))
else:
    np.asarray(jd.deconvolve(d["blurred"], d["kernel"], method=eval(setting)))
first = time.perf_counter() - start
phase = {"trace_s": "/jax/core/compile/jaxpr_trace_duration",
         "lower_s": "/jax/core/compile/jaxpr_to_mlir_module_duration",
         "backend_s": "/jax/core/compile/backend_compile_duration"}
print(json.dumps({"first_call_s": first, **{k: totals[v] for k, v in phase.items()}}))
"""


def scene(path: pathlib.Path) -> dict:
    sim = jd.simulate("camera", "circle", sensor_size=(346, 260), blur_length=40.0, seed=0)
    ev = heldout.thin(sim.events, EVENTS, seed=0)
    np.savez(path, x=ev.x, y=ev.y, t=ev.t, p=ev.p, sensor=np.array(ev.sensor_size),
             t0=sim.t_begin, t1=sim.t_end, blurred=sim.blurred.astype(np.float32), kernel=sim.kernel)
    return {"events": len(ev), "kernel_size": int(sim.kernel.shape[0])}


def run(path: pathlib.Path, kind: str, setting: str) -> dict:
    env = {**os.environ, "JAXDEBLUR_CACHE_DIR": "off"}
    out = subprocess.run([sys.executable, "-c", CHILD, str(path), kind, setting], capture_output=True,
                         text=True, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    rec = _common.record()
    start = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / "scene.npz"
        info = scene(path)
        for name, kw in ESTIMATOR.items():
            rows.append({"program": "estimate_kernel", "variant": name, "settings": kw,
                         **run(path, "estimator", json.dumps(kw))})
            print(rows[-1], flush=True)
        for name, expr in DECONVOLUTION.items():
            rows.append({"program": "deconvolve", "variant": name, "settings": expr,
                         **run(path, "deconvolution", expr)})
            print(rows[-1], flush=True)
    lines = [
        "# Cold compilation: where the first call's time goes",
        f"One 346x260 scene (camera, circle, 40 px, {info['events']:,} events, true kernel "
        f"{info['kernel_size']} px); each row a fresh process with the persistent cache off. Seconds of the "
        "first call: tracing (Python, jaxpr), lowering (StableHLO), XLA backend compile (summed over the "
        "call's programs), and the whole first call. Estimator rows switch stages off: their difference to "
        "the default is the stage's share.",
        "",
        "| program | variant | trace s | lower s | backend s | first call s |",
        "|---|---|---|---|---|---|",
    ]
    lines += [f"| {r['program']} | {r['variant']} | {r['trace_s']:.1f} | {r['lower_s']:.1f} | {r['backend_s']:.1f} | "
              f"{r['first_call_s']:.1f} |" for r in rows]
    paths = _common.write_results("compile_profile", {"scene": info, "rows": rows}, lines, rec,
                                  time.perf_counter() - start)
    print("wrote", *paths)


if __name__ == "__main__":
    main()
