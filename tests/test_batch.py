"""Batched frames: `estimate_kernels`, `deconvolve_batch`, `deblur_batch`, and the frames axis
sharded over 4 forced host devices (a subprocess).

References: the per-frame functions (`estimate_kernel`, `deconvolve`) and the simulator's ground
truth. Frames are 96x72 simulations; a light estimator config (no consistency pass, no
full-resolution refinement: fewer and cheaper solves, one solver instance fewer to compile) and
a short Cho config keep compiles few and cheap. Every batched
estimate in this module runs at `[B, N, L] = [4, 8, 12288]` (the equality frames' own bucket,
and `min_length` elsewhere), so the batched estimator compiles once for the module.
"""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from jaxdeblur import Cho, ChoConfig, Events, InputError, Wiener, deconvolve, event_edge_map, kernel_ncc, simulate
from jaxdeblur import _batch, pipeline
from jaxdeblur._estimate import KernelConfig, estimate_kernel, prepare_exposure
from jaxdeblur._solve import result_names
from jaxdeblur.pipeline import DeblurConfig

SENSOR = (96, 72)
# The cap makes every dense frame pad to L on its own (pinned in test_same_bucket), whatever the
# simulator's exact event counts.
LIGHT = dict(consistency=False, refine_steps=0, max_events=8192)
CONFIG = KernelConfig(**LIGHT)
L = 8192
B = 4
CHO = ChoConfig(outer_iterations=3, cg_iterations=5, init_cg_iterations=5)

# (pattern, blur length px): 96x72 frames whose windows pad to the same bucket, L.
SAME_BUCKET = (("circle", 25.0), ("wave", 25.0), ("spiral", 20.0))
# Thinned to every THIN-th event: their own buckets are below L.
SMALLER = (("circle", 20.0), ("wave", 20.0), ("spiral", 20.0))
THIN = 3


def _sim(pattern, blur):
    return simulate("camera", pattern, sensor_size=SENSOR, blur_length=blur, seed=0)


def _thin(events: Events, k: int) -> Events:
    e = events
    return Events(e.x[::k], e.y[::k], e.t[::k], e.p[::k], e.sensor_size)


def _too_few(sim) -> Events:
    """About 50 events over the exposure: every window below `min_events`."""
    return _thin(sim.events, 2000)


@pytest.fixture(scope="module")
def sims():
    return {(p, b): _sim(p, b) for p, b in SAME_BUCKET + SMALLER}


@pytest.fixture(scope="module")
def items(sims):
    """The batch of the equality tests: three motion frames and a too-few-events frame."""
    out = [(sims[k].events, sims[k].t_begin, sims[k].t_end) for k in SAME_BUCKET]
    s = sims[SAME_BUCKET[0]]
    return out + [(_too_few(s), s.t_begin, s.t_end)]


@pytest.fixture(scope="module")
def sharded_run(tmp_path_factory, items, blurred):
    """Start the 4-device subprocess early (it runs beside the tests in this process) on the
    exact stacked windows of `items`; the test collects it."""
    d = tmp_path_factory.mktemp("sharded")
    windows = _batch.stack_windows([prepare_exposure(*it, CONFIG).windows for it in items], L, B)
    np.savez(d / "windows.npz", x=windows.x, y=windows.y, s=windows.s, p=windows.p,
             count=windows.count, sensor=np.array(windows.sensor_size))
    images, kernels = blurred
    np.savez(d / "frames.npz", images=np.stack(images), k0=kernels[0], k1=kernels[1])
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4",
               JAX_PLATFORMS="cpu")
    cho = dict(outer_iterations=CHO.outer_iterations, cg_iterations=CHO.cg_iterations,
               init_cg_iterations=CHO.init_cg_iterations)
    proc = subprocess.Popen(
        [sys.executable, "-c", SHARDED_SCRIPT, str(d), json.dumps(LIGHT), json.dumps(cho)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    yield proc, d, windows
    if proc.poll() is None:
        proc.kill()


SHARDED_SCRIPT = r"""
import json, pathlib, sys
import jax  # XLA_FLAGS is set by the parent before this import
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec
from jaxdeblur import ChoConfig, _batch
from jaxdeblur._estimate import KernelConfig
from jaxdeblur._solve import result_names
from jaxdeblur._windows import Windows

d = pathlib.Path(sys.argv[1])
config = KernelConfig(**json.loads(sys.argv[2]))
devices = jax.devices()
assert len(devices) == 4, devices
z = np.load(d / "windows.npz")
windows = Windows(x=z["x"], y=z["y"], s=z["s"], p=z["p"], count=z["count"],
                  sensor_size=tuple(int(v) for v in z["sensor"]))
placed = _batch.place(windows, devices)
sol = _batch.solve_frames(windows, config, devices=devices)

cho = ChoConfig(**json.loads(sys.argv[3]))
f = np.load(d / "frames.npz")
images, kernels = list(f["images"]), [f["k0"], f["k1"]]
deconvolved = _batch.deconvolve_batch(images, kernels, config=cho, devices=devices)
# The same call's placed inputs and device output (2 frames padded to 4, one per device).
imgs, ks, cfgs = _batch.prepare_deconvolution(images, kernels, "cho", cho)
cfg = jax.tree.map(lambda *a: jax.numpy.stack(a), *[cfgs[i] for i in (0, 1, 0, 0)])
args = _batch.place((imgs[[0, 1, 0, 0]], ks[[0, 1, 0, 0]], cfg), devices)
deconv_out = _batch.deconvolver(tuple(devices))(*args)

info = {}
for name, arr in (("input_x", placed.x), ("output_displacement", sol.displacement),
                  ("deconv_input", args[0]), ("deconv_output", deconv_out)):
    sh = arr.sharding
    info[name] = {
        "named": isinstance(sh, NamedSharding),
        "spec": [None if a is None else str(a) for a in sh.spec] if isinstance(sh, NamedSharding) else None,
        "devices": sorted(dv.id for dv in sh.device_set),
        "shard_shapes": sorted(list(s.data.shape) for s in arr.addressable_shards),
    }
np.savez(d / "solution.npz", displacement=np.asarray(sol.displacement), loss=np.asarray(sol.loss),
         improvement=np.asarray(sol.improvement), result=np.asarray(result_names(sol.result)),
         steps=np.asarray(sol.steps), deconvolved=deconvolved)
(d / "sharding.json").write_text(json.dumps(info))
"""


@pytest.fixture(scope="module")
def batched(sharded_run, items):
    return _batch.estimate_kernels(items, config=CONFIG, batch_size=B)


@pytest.fixture(scope="module")
def per_frame(items):
    return [estimate_kernel(*it, config=CONFIG) for it in items[: len(SAME_BUCKET)]]


def test_same_bucket(items):
    """Pins the premise of the equality test: the motion frames pad to `L` on their own."""
    for it in items[: len(SAME_BUCKET)]:
        assert prepare_exposure(*it, CONFIG).windows.length == L


def test_batched_equals_per_frame(batched, per_frame, sims):
    for key, est, ref in zip(SAME_BUCKET, batched, per_frame):
        np.testing.assert_allclose(est.window_velocities, ref.window_velocities, rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(est.velocities, ref.velocities, rtol=1e-5, atol=1e-3)
        assert est.result_names == ref.result_names
        assert est.motion == ref.motion
        np.testing.assert_allclose(est.kernel, ref.kernel, atol=1e-6)
        np.testing.assert_array_equal(est.events_used, ref.events_used)
        # And a good estimate (kernel against the simulated one; a light config and short paths,
        # 2.5 to 3 px per window at 96x72).
        assert est.motion
        assert kernel_ncc(est.kernel, sims[key].kernel) >= 0.8


def test_too_few_events_frame_in_batch(batched):
    est = batched[-1]
    assert set(est.result_names) == {"too_few_events"}
    assert not est.motion
    k = est.kernel
    assert k.shape[0] % 2 == 1 and k[k.shape[0] // 2, k.shape[1] // 2] == pytest.approx(1.0)
    np.testing.assert_array_equal(est.velocities, 0.0)


def test_one_trace_across_batches_with_min_length(batched, sims):
    """Two calls whose frames' own buckets differ (below L, and L) and a partial last batch
    (1 frame padded to 4): with `min_length=L` no call retraces the batched estimator."""
    first = [(_thin(sims[k].events, THIN), sims[k].t_begin, sims[k].t_end) for k in SMALLER]
    w = sims[SAME_BUCKET[1]]
    second = [(w.events, w.t_begin, w.t_end)]
    assert all(prepare_exposure(*it, CONFIG).windows.length < L for it in first)
    before = _batch.num_traces()
    a = _batch.estimate_kernels(first, config=CONFIG, batch_size=B, min_length=L)
    b = _batch.estimate_kernels(second, config=CONFIG, batch_size=B, min_length=L)
    assert _batch.num_traces() == before  # the module's program, [4, 8, 12288]
    assert len(a) == 3 and len(b) == 1
    # The lone frame in a padded batch equals its result in the full batch of the fixture.
    np.testing.assert_allclose(b[0].velocities, batched[1].velocities, rtol=1e-5, atol=1e-3)
    # Padded to L in a batch of 4, each frame gives exactly its own per-frame estimate (the
    # jitter and the event subsets do not depend on the padded length).
    for key, it, est in zip(SMALLER, first, a):
        assert est.motion, key
        np.testing.assert_array_equal(est.velocities, estimate_kernel(*it, config=CONFIG).velocities)


def test_input_errors(items):
    ev, t0, t1 = items[0]
    with pytest.raises(InputError, match="frame 1: exposure must have t_end > t_begin"):
        _batch.estimate_kernels([items[0], (ev, t1, t0)], config=CONFIG)
    other = Events(np.array([1, 2]), np.array([1, 2]), np.array([t0, t1]), np.array([1, -1]), (50, 40))
    with pytest.raises(InputError, match="sensor size"):
        _batch.estimate_kernels([items[0], (other, t0, t1)], config=CONFIG, batch_size=B)
    with pytest.raises(InputError, match="batch_size"):
        _batch.estimate_kernels(items, config=CONFIG, batch_size=0)


@pytest.fixture(scope="module")
def blurred(sims):
    """Two 96x72 blurred frames with their true kernels; the second with added noise 0.01 (its
    noise-adaptive lam differs)."""
    rng = np.random.default_rng(0)
    a, b = sims[SAME_BUCKET[0]], sims[SAME_BUCKET[1]]
    noisy = np.clip(b.blurred + rng.normal(0, 0.01, b.blurred.shape), 0, 1).astype(np.float32)
    return [a.blurred.astype(np.float32), noisy], [a.kernel, b.kernel]


def test_deconvolve_batch_vmap_equals_per_frame(blurred):
    images, kernels = blurred
    assert kernels[0].shape != kernels[1].shape  # padding to the larger one is exercised
    imgs, ks, configs = _batch.prepare_deconvolution(images, kernels, "cho", CHO)
    lams = [float(c.lam) for c in configs]
    assert lams[1] > 2 * lams[0]  # each frame's own noise level sets its lam
    out = _batch.deconvolve_batch(images, kernels, config=CHO, vmap=True)
    loop = _batch.deconvolve_batch(images, kernels, config=CHO, vmap=False)
    for i in range(2):
        ref = np.asarray(deconvolve(images[i], ks[i], config=CHO))
        # float32 rounding (batched vs single FFTs and reductions), carried through 20 CG steps.
        np.testing.assert_allclose(out[i], ref, atol=2e-4)
        assert np.mean(np.abs(out[i] - ref)) < 1e-5
        np.testing.assert_array_equal(loop[i], ref)  # the loop is `deconvolve`'s program


@pytest.mark.parametrize("method", [Wiener(), Cho(edge_prior=1.0)], ids=["wiener", "cho-edge-prior"])
def test_deblur_batch(sims, items, method):
    """Motion frames are deconvolved as `deconvolve` does with the estimated kernel (and, with
    the edge prior, the events' edge map along the estimated trajectory); the too-few-events
    frame passes through unchanged."""
    frames = [sims[k].blurred.astype(np.float32) for k in SAME_BUCKET[:2]]
    frames.append(sims[SAME_BUCKET[0]].blurred.astype(np.float32))
    its = [(ev, fr, t0, t1) for (ev, t0, t1), fr in zip(items[:2] + items[3:], frames)]
    config = DeblurConfig(kernel=CONFIG, deconv=method)  # plain Cho's batch: tested above
    res = pipeline.deblur_batch(its, config=config, batch_size=B, min_length=L)
    assert [r.status for r in res] == ["deblurred", "deblurred", "no_motion"]
    np.testing.assert_array_equal(res[2].image, frames[2])
    _, ks, _ = _batch.prepare_deconvolution(frames[:2], [r.kernel for r in res[:2]], method, None)
    for i in range(2):
        edges = None
        if isinstance(method, Cho):
            traj = res[i].kernel_estimate.trajectory
            edges = event_edge_map(its[i][0], traj.times, traj.displacements, its[i][2], its[i][3])
        ref = np.asarray(deconvolve(frames[i], ks[i], method=method, edges=edges))
        np.testing.assert_array_equal(res[i].image, ref)
        assert res[i].timings["deconvolve"] > 0 and res[i].timings["kernel_solve"] > 0


def test_deblur_batch_with_a_length_uncertainty_deconvolves_each_frame_with_its_draws(sims, items):
    """`DeblurConfig(length_uncertainty=f)` in the batched path: each motion frame is
    deconvolved as `deconvolve` does with its own estimate's draws (`_uncertainty.py`)."""
    frames = [sims[k].blurred.astype(np.float32) for k in SAME_BUCKET[:2]]
    its = [(ev, fr, t0, t1) for (ev, t0, t1), fr in zip(items[:2], frames)]
    config = DeblurConfig(kernel=CONFIG, length_uncertainty=0.05)
    res = pipeline.deblur_batch(its, config=config, batch_size=B, min_length=L)
    _, ks, _ = _batch.prepare_deconvolution(frames, [r.kernel for r in res], Cho(), None)
    for i in range(2):
        mean, draws = res[i].uncertainty.kernels()
        np.testing.assert_allclose(res[i].kernel, mean)
        np.testing.assert_array_equal(res[i].uncertainty.trajectory, res[i].kernel_estimate.trajectory.displacements)
        ref = np.asarray(deconvolve(frames[i], ks[i], kernel_samples=draws))
        np.testing.assert_array_equal(res[i].image, ref)


def test_sharded_over_four_devices(sharded_run, blurred):
    proc, d, windows = sharded_run
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-3000:]
    info = json.loads((d / "sharding.json").read_text())
    for name in ("input_x", "output_displacement", "deconv_input", "deconv_output"):
        assert info[name]["named"] and info[name]["spec"][0] == "frames", info[name]
        assert info[name]["devices"] == [0, 1, 2, 3]
        assert len(info[name]["shard_shapes"]) == 4
        assert all(s[0] == 1 for s in info[name]["shard_shapes"])  # one frame per device
    four = np.load(d / "solution.npz")
    one = jax.device_get(_batch.solve_frames(windows, CONFIG, devices=jax.devices()[:1]))
    # To float32 rounding, not bitwise: the partitioned program orders some float32 sums
    # differently (measured: at most 1.5e-7 px on displacements of about 3 px, the same result
    # codes and step counts in every window, improvement within 1.9e-6).
    np.testing.assert_allclose(four["displacement"], np.asarray(one.displacement), rtol=1e-7, atol=4e-7)
    np.testing.assert_array_equal(four["result"], np.asarray(result_names(one.result)))
    np.testing.assert_array_equal(four["steps"], np.asarray(one.steps))
    np.testing.assert_allclose(four["improvement"], np.asarray(one.improvement), rtol=1e-5, atol=5e-6)
    # Deconvolution on 4 devices against `deconvolve` per frame (kernels padded alike).
    images, kernels = blurred
    _, ks, _ = _batch.prepare_deconvolution(images, kernels, "cho", CHO)
    for i in range(2):
        ref = np.asarray(deconvolve(images[i], ks[i], config=CHO))
        np.testing.assert_allclose(four["deconvolved"][i], ref, atol=2e-4)
        assert np.mean(np.abs(four["deconvolved"][i] - ref)) < 1e-5
