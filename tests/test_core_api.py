"""The pure core as public API: padded windows in, displacements and the kernel out, under the
caller's own `jax.jit`, `jax.vmap` and `jax.grad`; the compile helper and cache; FrameStatus.

One small scene (96x72, 12 px of blur) and one window length: every test reuses the same
compiled programs (module-scoped fixtures)."""

import json
import os
import subprocess
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdeblur
from jaxdeblur import (
    FrameStatus,
    KernelConfig,
    estimate_windows,
    kernel_from_displacements,
    make_windows,
    rasterise_kernel,
)
from jaxdeblur._compile import CPU_COMPILER_OPTIONS, compiler_options, jit
from jaxdeblur._solve import result_names
from jaxdeblur._trajectory import dense_trajectory, point_velocities, samples_for

SIZE = 21  # kernel size of the tests (12 px of blur)
# The consistency pass off: the transformations compose with the core alike without it (the
# sweep tests vmap the default core), and each call does fewer solves.
CONFIG = KernelConfig(n_windows=6, consistency=False)
LENGTH = 16384  # one padded window length for both frames (make_windows's min_length)


def _windows(pattern):
    sim = jaxdeblur.simulate("camera", pattern, sensor_size=(96, 72), blur_length=12.0, seed=0)
    win, info = make_windows(
        sim.events, sim.t_begin, sim.t_end, n_windows=CONFIG.n_windows,
        window_length=float(CONFIG.window_length), min_length=LENGTH,
    )
    assert win.length == LENGTH
    return sim, win, info


def pipeline(win, config, key):
    """A user's own composition: windows -> displacements -> kernel, all in JAX."""
    sol = estimate_windows(win, config, key)
    kernel = kernel_from_displacements(sol.displacement, SPACING, WINDOW, size=SIZE)
    return sol, kernel


@pytest.fixture(scope="module")
def frames():
    return [_windows("circle"), _windows("line")]


SPACING = 0.04 / CONFIG.n_windows  # s, the default 40 ms exposure
WINDOW = float(CONFIG.window_length) * SPACING


@pytest.fixture(scope="module")
def compiled():
    return jax.jit(pipeline, compiler_options=compiler_options())


@pytest.fixture(scope="module")
def solved(frames, compiled):
    key = jax.random.PRNGKey(0)
    return [compiled(win, CONFIG, key) for _, win, _ in frames]


def test_user_jit_gives_the_motion_and_the_kernel(frames, solved):
    for (sim, win, info), (sol, kernel) in zip(frames, solved):
        assert info.spacing == pytest.approx(SPACING) and info.length == pytest.approx(WINDOW)
        # Each window's displacement is the true motion over it, to a fraction of a pixel.
        truth = np.stack([np.interp(t + np.array([-0.5, 0.5]) * WINDOW, sim.trajectory_times,
                                    sim.trajectory[:, k]) for t in info.times for k in range(2)])
        truth = (truth[:, 1] - truth[:, 0]).reshape(-1, 2)
        np.testing.assert_allclose(np.asarray(sol.displacement), truth, atol=0.6)
        k = np.asarray(kernel)
        assert k.shape == (SIZE, SIZE) and k.min() >= 0
        np.testing.assert_allclose(k.sum(), 1.0, rtol=1e-5)
        pad = (SIZE - sim.kernel.shape[0]) // 2
        truth_k = np.pad(sim.kernel, pad) if pad >= 0 else sim.kernel[-pad:pad, -pad:pad]
        assert jaxdeblur.kernel_ncc(k, truth_k) > 0.8


def test_kernel_matches_the_host_route(solved):
    """The jnp kernel equals numpy's dense trajectory + rasterise_kernel (float32 rounding)
    when the time steps are the host's (none longer than 0.25 px)."""
    for sol, _ in solved:
        u = np.asarray(sol.displacement, np.float64)
        v = point_velocities(u / WINDOW, WINDOW / SPACING, taper=CONFIG.taper)
        S = samples_for(v, SPACING)
        _, disp = dense_trajectory(v, SPACING, samples_per_interval=S)
        assert np.max(np.hypot(*np.diff(disp, axis=0).T)) <= 0.25
        ref = rasterise_kernel(disp, size=SIZE)
        ours = jax.jit(lambda d: kernel_from_displacements(
            d, SPACING, WINDOW, size=SIZE, samples_per_interval=S))(jnp.asarray(u, jnp.float32))
        np.testing.assert_allclose(np.asarray(ours), ref, atol=2e-7)
        # Without the correction: u / T straight into the quadratic fit.
        _, disp0 = dense_trajectory(u / WINDOW, SPACING, samples_per_interval=S)
        plain = kernel_from_displacements(jnp.asarray(u, jnp.float32), SPACING, WINDOW, size=SIZE,
                                          samples_per_interval=S, midpoint_correction=False)
        np.testing.assert_allclose(np.asarray(plain), rasterise_kernel(disp0, size=SIZE), atol=2e-7)


def test_vmap_over_two_frames_equals_a_loop(frames, solved):
    stacked = jax.tree.map(lambda *a: np.stack(a), *[win for _, win, _ in frames])
    batched = jax.jit(jax.vmap(pipeline, in_axes=(0, None, None)),
                      compiler_options=compiler_options())(stacked, CONFIG, jax.random.PRNGKey(0))
    sol, kernel = batched
    for i, (s1, k1) in enumerate(solved):
        # The batched and single programs sum the IWE in different float orders, and the
        # bilinear votes make the objective kinked: solves can stop a few thousandths of a
        # pixel apart.
        np.testing.assert_allclose(np.asarray(sol.displacement[i]), np.asarray(s1.displacement),
                                   atol=5e-3)
        np.testing.assert_array_equal(np.reshape(result_names(sol.result), (len(solved), -1))[i],
                                      result_names(s1.result))
        np.testing.assert_allclose(np.asarray(kernel[i]), np.asarray(k1), atol=2e-4)


def test_grad_of_the_kernel_wrt_the_displacements(solved):
    u = jnp.asarray(solved[0][0].displacement)
    weights = jnp.asarray(np.random.default_rng(1).uniform(size=(SIZE, SIZE)), jnp.float32)

    def score(d):
        return jnp.sum(weights * kernel_from_displacements(d, SPACING, WINDOW, size=SIZE))

    grad = np.asarray(jax.jit(jax.grad(score))(u))
    f = jax.jit(score)
    h = 0.02  # px
    fd = np.zeros_like(grad)
    for i in range(u.shape[0]):
        for k in range(2):
            e = jnp.zeros_like(u).at[i, k].set(h)
            fd[i, k] = (float(f(u + e)) - float(f(u - e))) / (2 * h)
    # Bilinear splatting is piecewise linear in position: a central difference across a pixel
    # edge averages two slopes. Measured on the 6-window circle (h = 0.02 px): largest
    # difference 1.5e-3, against gradients up to 0.052.
    np.testing.assert_allclose(grad, fd, atol=1e-3, rtol=0.05)
    assert np.abs(grad).max() > 5e-3


def test_grad_of_the_optimal_loss_wrt_sigma(frames, compiled):
    """Envelope theorem: d(loss at the solution)/d(sigma) is the partial derivative at the
    solution, compared with re-running the whole estimator at sigma +- h."""
    win = frames[0][1]
    key = jax.random.PRNGKey(0)

    def total(sigma):
        config = eqx.tree_at(lambda c: c.sigma, CONFIG, sigma)
        return jnp.sum(estimate_windows(win, config, key).loss)

    sigma = jnp.float32(CONFIG.sigma)
    grad = float(jax.jit(jax.grad(total), compiler_options=compiler_options())(sigma))

    def rerun(s):
        config = eqx.tree_at(lambda c: c.sigma, CONFIG, jnp.float32(s))
        return float(jnp.sum(compiled(win, config, key)[0].loss))

    h = 0.05
    fd = (rerun(float(sigma) + h) - rerun(float(sigma) - h)) / (2 * h)
    # Measured: grad 12.514, central difference 12.501 (relative 1.1e-3; the re-solves move
    # the solution, and the envelope theorem makes that a second-order change).
    assert grad == pytest.approx(fd, rel=0.01)
    assert abs(grad) > 1e-3


def test_compile_helper_is_lazy_and_matches_direct_options():
    """`jit` picks CPU_COMPILER_OPTIONS on CPU at the first call and computes the same."""

    def f(x):
        return jnp.cumsum(jnp.sin(x) * 3.0) / (1.0 + x * x)

    x = jnp.linspace(0.0, 3.0, 257)
    ours = jit(f)
    assert ours.__name__ == "f" and not ours.built  # nothing decided before the call
    got = ours(x)
    assert jax.default_backend() != "cpu" or compiler_options() == CPU_COMPILER_OPTIONS
    direct = eqx.filter_jit(f, compiler_options=compiler_options() or None)(x)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(direct))


def test_cli_uses_the_cache_directory_of_the_environment(tmp_path):
    """The command line turns the persistent cache on, in JAXDEBLUR_CACHE_DIR ("off":
    disabled). A small Wiener deconvolution compiles a few programs: they land there."""
    frame = np.random.default_rng(0).uniform(size=(24, 32)).astype(np.float32)
    np.save(tmp_path / "frame.npy", frame)
    np.save(tmp_path / "k.npy", np.full((3, 3), 1 / 9, np.float32))
    env = dict(os.environ, JAXDEBLUR_CACHE_DIR=str(tmp_path / "cache"))
    env["PYTHONPATH"] = os.pathsep.join([os.getcwd(), env.get("PYTHONPATH", "")])
    code = ("import sys, jax, jaxdeblur.cli as c; r = c.main(sys.argv[1:]); "
            "print('CACHE', jax.config.jax_compilation_cache_dir); sys.exit(r)")
    args = ["deconvolve", "--frame", str(tmp_path / "frame.npy"), "--kernel", str(tmp_path / "k.npy"),
            "--out", str(tmp_path / "out.npy"), "--deconv", "wiener"]
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                         env=env)
    assert out.returncode == 0, out.stderr
    assert f"CACHE {tmp_path / 'cache'}" in out.stdout
    assert any((tmp_path / "cache").iterdir())
    env["JAXDEBLUR_CACHE_DIR"] = "off"
    off = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                         env=env)
    assert off.returncode == 0, off.stderr
    assert "CACHE None" in off.stdout


def test_frame_status_values_are_the_report_strings():
    assert {s.name: s.value for s in FrameStatus} == {
        "DEBLURRED": "deblurred", "NO_MOTION": "no_motion", "TOO_FEW_EVENTS": "too_few_events",
        "MOTION": "motion", "FAILED": "failed",
    }
    assert FrameStatus.NO_MOTION == "no_motion" and f"{FrameStatus.DEBLURRED}" == "deblurred"
    assert json.dumps({"status": FrameStatus.TOO_FEW_EVENTS}) == '{"status": "too_few_events"}'
    assert FrameStatus("failed") is FrameStatus.FAILED


def test_core_names_are_public():
    for name in ("make_windows", "Windows", "WindowInfo", "estimate_windows", "WindowSolution",
                 "kernel_from_displacements", "compiler_options", "enable_compilation_cache",
                 "FrameStatus"):
        assert hasattr(jaxdeblur, name), name
    assert isinstance(jaxdeblur.make_windows(*_tiny_exposure(), n_windows=2)[0], jaxdeblur.Windows)


def _tiny_exposure():
    ev = jaxdeblur.Events(x=np.array([1, 2, 3]), y=np.array([1, 1, 1]),
                          t=np.array([0.0, 0.01, 0.02]), p=np.array([1, -1, 1]),
                          sensor_size=(8, 8))
    return ev, 0.0, 0.02


class _Scaled(eqx.Module):
    """A small argument like the estimator's: an array field and a static one."""

    gain: jax.Array
    power: int = eqx.field(static=True)


def test_program_cache_runs_the_exported_program_and_a_new_process_skips_the_trace(tmp_path):
    """Inside `program_cache`, a function jitted with an `out_structure` runs its `jax.export`ed
    program: the same values as the direct call, kept in the folder, and read back (no new
    trace) by a fresh function object, as by a later process."""
    from jaxdeblur._compile import program_cache

    traces = []

    def fn(a, x, key):
        traces.append(1)
        return {"y": a.gain * x ** a.power + jax.random.uniform(key, x.shape), "n": jnp.sum(x > 0.5)}

    def structure():
        return {"y": 0, "n": 0}

    args = (_Scaled(jnp.float32(1.5), 3), np.linspace(0, 1, 12, dtype=np.float32).reshape(3, 4),
            jax.random.PRNGKey(3))
    direct = jit(fn)(*args)
    with program_cache(tmp_path):
        first = jit(fn, out_structure=structure)(*args)
        n_traced = len(traces)
        again = jit(fn, out_structure=structure)(*args)  # a fresh object: reads the artifact
    assert len(traces) == n_traced == 2  # the direct call and the export; none for `again`
    (artifact,) = tmp_path.glob("fn-*.jaxexport")
    for out in (first, again):
        np.testing.assert_array_equal(np.asarray(out["y"]), np.asarray(direct["y"]))
        assert int(out["n"]) == int(direct["n"])
    with program_cache(tmp_path):  # another static value is another program
        jit(fn, out_structure=structure)(_Scaled(jnp.float32(1.5), 2), *args[1:])
    assert len(list(tmp_path.glob("fn-*.jaxexport"))) == 2 and artifact.exists()


def test_cli_keeps_the_estimators_traced_program(tmp_path):
    """A second `jaxdeblur kernel` process runs the estimator's exported program from the cache:
    no trace of the core, and the same kernel as the first."""
    sim = jaxdeblur.simulate("camera", "circle", sensor_size=(64, 48), blur_length=10.0, seed=0)
    jaxdeblur.write_events(tmp_path / "ev.npz", sim.events)
    env = dict(os.environ, JAXDEBLUR_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("JAXDEBLUR_PROGRAM_CACHE", None)
    env["PYTHONPATH"] = os.pathsep.join([os.getcwd(), env.get("PYTHONPATH", "")])
    code = ("import sys, jaxdeblur.cli as c, jaxdeblur._solve as s; r = c.main(sys.argv[1:]); "
            "print('TRACES', s.num_traces()); sys.exit(r)")
    kernels = []
    for run in ("first", "second"):
        out = tmp_path / f"{run}.npy"
        proc = subprocess.run([sys.executable, "-c", code, "kernel", "--events", str(tmp_path / "ev.npz"),
                               "--exposure", str(sim.t_begin), str(sim.t_end), "--out", str(out)],
                              capture_output=True, text=True, env=env)
        assert proc.returncode == 0, proc.stderr
        assert f"TRACES {1 if run == 'first' else 0}" in proc.stdout, proc.stdout
        kernels.append(np.load(out))
    assert len(list((tmp_path / "cache" / "programs").glob("*.jaxexport"))) == 1
    np.testing.assert_array_equal(kernels[0], kernels[1])
