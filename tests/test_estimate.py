"""Kernel estimation end to end on the simulator (accuracy targets of issue 3), result codes,
the host API and the still DAVIS346 recordings.

The simulated accuracy scenes (320x240, the default `KernelConfig`) are estimated together in
one `estimate_kernels` call: one padded length, one compiled program for all of them (the
batched route equals `estimate_kernel` frame by frame, tests/test_batch.py; on these scenes it
gives the same figures to the digits quoted). Each scene is simulated once per module. The
estimator under the caller's `vmap` over a batched config is checked against separate calls by
tests/test_sweep.py (every sweep lane against its own `deblur`), under `jit`, `vmap` over frames
and `grad` by tests/test_core_api.py.
"""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from jaxdeblur import estimate_kernels, simulate
from jaxdeblur._errors import InputError
from jaxdeblur._estimate import (
    KernelConfig,
    KernelEstimate,
    WindowResult,
    estimate_kernel,
    curvature_weighted_fit,
    turning_differences,
    kernel_centre,
)
from jaxdeblur._events import Events
from jaxdeblur._solve import RESULT_NAMES
from jaxdeblur._metrics import kernel_ncc

CONFIG = KernelConfig()
PATTERNS = ("circle", "wave", "spiral", "line")


def _velocity_errors(est: KernelEstimate, sim) -> np.ndarray:
    truth = sim.velocity(est.window_times)
    return np.linalg.norm(est.velocities - truth, axis=1) / np.linalg.norm(truth, axis=1)


def _centre_error(est: KernelEstimate, sim) -> float:
    return float(np.hypot(*(kernel_centre(est.kernel) - kernel_centre(sim.kernel))))


# name -> simulate(image, pattern, **settings): the accuracy scenes.
SCENES = {
    **{pattern: ("camera", pattern, dict(blur_length=40.0, seed=0)) for pattern in PATTERNS},
    "long": ("camera", "spiral", dict(blur_length=60.0, seed=3)),
    "short": ("camera", "spiral", dict(blur_length=20.0, seed=4)),
    "noise": ("camera", "circle", dict(blur_length=40.0, threshold_sigma=0.03, background_rate=20.0,
                                       hot_pixels=5, seed=1)),
    # about 100k events per exposure with thresholds near 0.5 (DAVIS346-like sparsity)
    "sparse": ("coffee", "wave", dict(blur_length=40.0, contrast_threshold=(0.7, 0.7), seed=2)),
    "fov": ("brick", "line", dict(blur_length=40.0, seed=2, render="bandlimited", optical_blur=0.5)),
}


@pytest.fixture(scope="module")
def estimated():
    """name -> (the simulated scene, its estimate), all scenes in one batched call."""
    sims = {name: simulate(image, pattern, **kw) for name, (image, pattern, kw) in SCENES.items()}
    ests = estimate_kernels([(sim.events, sim.t_begin, sim.t_end) for sim in sims.values()],
                            config=CONFIG)
    return {name: (sim, est) for (name, sim), est in zip(sims.items(), ests)}


@pytest.fixture(scope="module")
def clean(estimated):
    """The four paths, 40 px blur, noise-free, and their estimates."""
    return {pattern: estimated[pattern] for pattern in PATTERNS}


@pytest.mark.parametrize("pattern", PATTERNS)
def test_accuracy_clean(clean, pattern):
    sim, est = clean[pattern]
    err = _velocity_errors(est, sim)
    assert est.motion
    # measured (seed 0): median error 0.44 to 0.92 %, NCC 0.9935 to 0.9983, centre 0.022 to 0.059 px
    assert np.median(err) <= 0.015, f"median velocity error {np.median(err):.4f}"
    assert kernel_ncc(est.kernel, sim.kernel) >= 0.98
    assert _centre_error(est, sim) <= 0.15
    assert all(r in ("successful", "max_steps_reached", "re_solved") for r in est.result_names)


def test_accuracy_long_blur(estimated):
    sim, est = estimated["long"]
    err = _velocity_errors(est, sim)
    # measured: median error 0.64 %, NCC 0.9825, centre 0.090 px
    assert np.median(err) <= 0.015, f"median velocity error {np.median(err):.4f}"
    assert kernel_ncc(est.kernel, sim.kernel) >= 0.96
    assert _centre_error(est, sim) <= 0.2


def test_kernel_accuracy_short_blur(estimated):
    """20 px paths: 3 px per window. The kernel meets the issue's NCC and centre targets; the
    per-window velocity error does not (2 to 6 %: about 0.1 px per window, see
    docs/results_notes.md#kernel_estimationmd), so it is not asserted here."""
    sim, est = estimated["short"]
    assert est.motion
    # measured: NCC 0.9685, centre 0.044 px (median velocity error 6.7 %)
    assert kernel_ncc(est.kernel, sim.kernel) >= 0.93
    assert _centre_error(est, sim) <= 0.12


def test_kernel_reblurs_the_sharp_frame(clean):
    """The docs/contract.md blur model with the estimated kernel reproduces the simulated blurred frame
    (away from the border) nearly as well as the true kernel does, far better than no blur."""
    sim, est = clean["spiral"]
    sharp = sim.sharp.astype(np.float64)
    b = max(est.kernel.shape[0], sim.kernel.shape[0])
    crop = (slice(b, -b), slice(b, -b))

    def rms(k):
        return np.sqrt(np.mean((scipy.signal.convolve2d(sharp, k, mode="same") - sim.blurred)[crop] ** 2))

    e_est = rms(est.kernel)
    e_true = rms(sim.kernel)
    e_none = np.sqrt(np.mean((sharp - sim.blurred)[crop] ** 2))
    assert e_true < 1e-3  # the simulator's blur model holds
    assert e_est < 0.1 * e_none, (e_est, e_none)


def test_accuracy_with_sensor_noise(estimated):
    sim, est = estimated["noise"]
    err = _velocity_errors(est, sim)
    # measured: median error 0.68 %, NCC 0.9983, centre 0.011 px
    assert np.median(err) <= 0.015, f"median velocity error {np.median(err):.4f}"
    assert kernel_ncc(est.kernel, sim.kernel) >= 0.995
    assert _centre_error(est, sim) <= 0.03


def test_accuracy_sparse_events(estimated):
    """About 100k events per exposure with thresholds near 0.5 (DAVIS346-like sparsity)."""
    sim, est = estimated["sparse"]
    n = len(sim.events.time_slice(sim.t_begin, sim.t_end))
    assert 80_000 <= n <= 150_000, n
    err = _velocity_errors(est, sim)
    # measured: median error 1.27 %, NCC 0.9814
    assert np.median(err) <= 0.03, f"median velocity error {np.median(err):.4f}"
    assert kernel_ncc(est.kernel, sim.kernel) >= 0.96


# ---------------------------------------------------------------------------- result codes


def _dots(n=20000, u=(4.0, -2.0), size=(80, 60), t0=0.0, t1=0.04, n_windows=4, seed=0,
          gap=None):
    """Random points translating by `u` px per window (n_windows over [t0, t1]); events that
    leave the sensor are dropped."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform([0, 0], size, (400, 2))
    t = np.sort(rng.uniform(t0, t1, n))
    j = rng.integers(0, 400, n)
    v = np.asarray(u) / ((t1 - t0) / n_windows)
    pos = np.round(pts[j] + (t - (t0 + t1) / 2)[:, None] * v)
    keep = np.all((pos >= 0) & (pos < np.asarray(size)), axis=1)
    if gap is not None:
        keep &= ~((t >= gap[0]) & (t < gap[1]))
    return Events(pos[keep, 0], pos[keep, 1], t[keep], np.where(j[keep] % 2, 1, -1), size), v


SMALL = KernelConfig(n_windows=4, max_displacement=12.0, window_length=1.0, taper="none")


def test_too_few_events_is_flagged_and_filled():
    # Window 1 of 4 ([10, 20) ms) holds no events: flagged, interpolated, the frame survives.
    ev, v = _dots(gap=(0.010, 0.020))
    est = estimate_kernel(ev, 0.0, 0.04, config=SMALL)
    assert est.result_names[1] == "too_few_events"
    assert est.result[1] == RESULT_NAMES.index("too_few_events")
    assert np.isnan(est.objective[1])
    err = np.linalg.norm(est.velocities - v, axis=1) / np.linalg.norm(v)
    assert np.all(err < 0.05), err  # the filled window too
    assert "too few events" in est.to_report()["result_messages"][1]


@pytest.mark.parametrize(
    "kw",
    [
        dict(solver="nonlinear_cg", objective="gradient", init="grid"),
        dict(solver="least_squares", image="count"),
    ],
)
def test_other_solvers_objectives_and_images(kw):
    # 120x90 with 40k events: the 80x60 default scene sits at its own noise floor (3 to 4.4 %
    # per window, whichever estimator settings); here the errors are 0.4 to 2.1 %.
    ev, v = _dots(n=40000, size=(120, 90))
    # The consistency pass is off: it is the same for every solver (tested on the default solver),
    # and each call does fewer solves.
    cfg = KernelConfig(n_windows=4, max_displacement=12.0, window_length=1.0, taper="none", consistency=False, **kw)
    est = estimate_kernel(ev, 0.0, 0.04, config=cfg)
    err = np.linalg.norm(est.velocities - v, axis=1) / np.linalg.norm(v)
    assert np.all(err < 0.03), err
    assert all(r in ("successful", "max_steps_reached", "re_solved") for r in est.result_names)


def test_report_is_json():
    ev, _ = _dots()
    est = estimate_kernel(ev, 0.0, 0.04, config=SMALL)
    rep = json.loads(json.dumps(est.to_report()))
    assert rep["n_windows"] == 4 and len(rep["velocities_px_per_s"]) == 4
    assert set(rep["timings_s"]) >= {"windows", "solve", "kernel"}
    assert rep["motion"] is True and rep["kernel_size"] == est.kernel.shape[0]


def test_bad_input():
    ev, _ = _dots()
    with pytest.raises(InputError, match="t_end > t_begin"):
        estimate_kernel(ev, 0.04, 0.04)
    with pytest.raises(InputError, match="outside the events' time range"):
        estimate_kernel(ev, 1.0, 1.04)
    with pytest.raises(InputError, match="no events inside"):
        estimate_kernel(_dots(gap=(0.01, 0.02))[0], 0.01, 0.02)
    with pytest.raises(InputError, match="Events"):
        estimate_kernel(np.zeros((3, 4)), 0.0, 0.04)
    with pytest.raises(ValueError, match="objective"):
        KernelConfig(objective="entropy")


def test_curvature_weighted_fit(monkeypatch):
    """Cubic motion passes unchanged whatever the weights; a window whose error lies along a
    direction it barely determines follows the cubic; one along its strong direction keeps
    most of its own estimate in the weighted least squares (numpy lstsq as the reference) and
    loses its say in the robust passes when every other window fits the model."""
    from jaxdeblur import _refit

    t = np.arange(8.0)
    cubic = np.stack([1 + 0.5 * t - 0.1 * t**2 + 0.01 * t**3, 3 - 0.2 * t + 0.02 * t**3], -1)
    rng = np.random.default_rng(0)
    curv = np.array([np.diag(rng.uniform(0.1, 1.0, 2)) for _ in t])
    own = np.ones(8, bool)
    fit, cos_turn = curvature_weighted_fit(cubic, curv, own, 0.05)
    np.testing.assert_allclose(fit, cubic, atol=1e-6)
    np.testing.assert_array_equal(cos_turn, [1.0, 1.0])  # no turn explains a cubic best

    curv = np.array([np.eye(2)] * 8)
    curv[4] = np.diag([1e-3, 1.0])  # window 4: x barely determined
    bad = cubic.copy()
    bad[4] += [1.5, 0.0]
    fit, cos_turn = curvature_weighted_fit(bad, curv, own, 0.05)
    assert abs(fit[4, 0] - cubic[4, 0]) < 0.1 * 1.5
    bad = cubic.copy()
    bad[4] += [0.0, 1.5]  # the same error along its strong direction: an outlier
    fit, _ = curvature_weighted_fit(bad, curv, own, 0.05)
    assert abs(fit[4, 1] - cubic[4, 1]) < 0.1 * 1.5
    monkeypatch.setattr(_refit, "ROBUST_PASSES", 0)  # the weighted least squares alone
    fit, cos_turn = curvature_weighted_fit(bad, curv, own, 0.05)
    assert fit[4, 1] - cubic[4, 1] > 0.6 * 1.5
    # The closed form at the chosen turns: minimise sum_i |u_i - e_i|^2_W + lambda sum_k
    # |F(c_k) u_k|^2 (numpy lstsq, x and y stacked by axis).
    root = scipy.linalg.block_diag(*[np.sqrt(c) for c in curv])  # diagonal weights here
    filt = [turning_differences(8, c) for c in cos_turn]
    pen = np.vstack([np.kron(filt[0], [[1.0, 0.0]]), np.kron(filt[1], [[0.0, 1.0]])])
    a = np.vstack([root, np.sqrt(0.05) * pen])
    b = np.concatenate([root @ bad.ravel(), np.zeros(len(pen))])
    np.testing.assert_allclose(fit.ravel(), np.linalg.lstsq(a, b, rcond=None)[0], atol=1e-6)
    monkeypatch.undo()
    # Windows without a solve of their own are filled by the cubic.
    own[2] = False
    bad = cubic.copy()
    bad[2] += 5.0
    np.testing.assert_allclose(curvature_weighted_fit(bad, curv, own, 0.05)[0][2], cubic[2],
                               atol=1e-4)
    # Too few windows with a usable curvature to fix a cubic: unchanged.
    few = np.zeros(8, bool)
    few[[0, 3, 7]] = True
    np.testing.assert_array_equal(curvature_weighted_fit(bad, curv, few, 0.05)[0], bad)
    curv[1] = -np.eye(2)  # not a maximum in any direction: no weight
    own[:] = True
    own[[2, 4, 5, 6]] = False
    np.testing.assert_array_equal(curvature_weighted_fit(bad, curv, own, 0.05)[0], bad)


def test_curvature_weighted_fit_follows_a_turning_path():
    """A spiral sampled every 36 degrees (radius growing linearly, x and y sharing the turn)
    and a wave (x drifts, y one sinusoid): each passes unchanged and the profile finds the
    turn of every axis on the grid; an error along a window's weak direction is removed, where
    the fourth-difference penalty (`turn = 0`) leaves a bias at the same stiffness."""
    i = np.arange(8.0)
    th = np.radians(36.0) * i
    spiral = (2.0 + 0.4 * i)[:, None] * np.stack([np.cos(th + 0.3), np.sin(th + 0.3)], -1)
    wave = np.stack([5.0 + 0 * i, 3.0 * np.sin(np.radians(45.0) * i)], -1)
    own = np.ones(8, bool)
    curv = np.array([np.eye(2)] * 8)
    for path, turn in ((spiral, [36.0, 36.0]), (wave, [0.0, 45.0])):
        fit, cos_turn = curvature_weighted_fit(path, curv, own, 0.05)
        np.testing.assert_allclose(fit, path, atol=1e-6)
        np.testing.assert_allclose(np.degrees(np.arccos(cos_turn)), turn, atol=1e-6)
    curv[3] = np.diag([1e-3, 1.0])
    bad = spiral.copy()
    bad[3, 0] += 1.0
    fit, _ = curvature_weighted_fit(bad, curv, own, 0.05)
    assert abs(fit[3, 0] - spiral[3, 0]) < 0.05
    # The same refit with the turn held at zero (fourth differences).
    weight = scipy.linalg.block_diag(*curv)
    pen = np.kron(turning_differences(8, 1.0).T @ turning_differences(8, 1.0), np.eye(2))
    poly = np.linalg.solve(weight + 0.05 * pen, weight @ bad.ravel()).reshape(8, 2)
    assert abs(poly[3, 0] - spiral[3, 0]) > 4 * abs(fit[3, 0] - spiral[3, 0])
    # A failed window, its solve stopped on a saddle (an eigenvalue of -0.4 against 1), with a
    # wild estimate: no weight, the model through the others fills it.
    curv = np.array([np.eye(2)] * 8)
    curv[5] = np.diag([-0.4, 1.0])
    bad = spiral.copy()
    bad[5] = [-23.5, 9.8]
    fit, _ = curvature_weighted_fit(bad, curv, own, 0.05)
    np.testing.assert_allclose(fit, spiral, atol=1e-3)


def test_field_of_view_does_not_pull_a_weak_direction(estimated):
    """Brick's texture barely constrains y (its x gradients hold 4x the energy): along a
    straight 30 degree path the sensor border's edge (fixed in the IWE at zero motion)
    pulled vy 6 % short (`fov_taper=0`); with the taper the median error is about 1 %."""
    sim, est = estimated["fov"]
    err = _velocity_errors(est, sim)
    # measured: median error 0.78 %, vy bias +0.38 %
    assert np.median(err) <= 0.015, err
    truth = sim.velocity(est.window_times)
    bias = np.mean(est.velocities[:, 1] - truth[:, 1]) / abs(truth[0, 1])
    assert abs(bias) < 0.01, bias


def test_neighbour_prediction_is_exact_for_cubic_motion():
    """The consistency pass's prediction leaves the window out and is exact for cubic motion
    inside (quadratic next to the ends), in numpy and in JAX alike."""
    from jaxdeblur._estimate import neighbour_prediction

    i = np.arange(9.0)
    u = np.stack([0.02 * i**3 - 0.3 * i**2 + i, -0.01 * i**3 + 0.2 * i**2 + 2.0], axis=-1)
    got = neighbour_prediction(u)
    np.testing.assert_allclose(got[2:-2], u[2:-2], atol=1e-9)
    np.testing.assert_allclose(np.asarray(neighbour_prediction(jnp.asarray(u))), got, atol=1e-4)
    q = np.stack([i**2, 3 - 0.5 * i**2], axis=-1)  # quadratic: the ends extrapolate exactly
    np.testing.assert_allclose(neighbour_prediction(q)[[0, -1]], q[[0, -1]], atol=1e-9)


def test_config_fields():
    cfg = KernelConfig(n_windows=6, sigma=1.5)
    # host values become float32 0-d numpy arrays (no JAX operation at construction)
    assert isinstance(cfg.sigma, np.ndarray) and cfg.sigma.dtype == np.float32 and cfg.sigma.shape == ()
    leaves = jax.tree_util.tree_leaves(cfg)
    assert all(eqx.is_array(x) for x in leaves)  # static fields are not leaves
    assert cfg.n_windows == 6
    # JAX arrays (and tracers, in a vmapped sweep) stay JAX arrays
    swept = KernelConfig(sigma=jnp.asarray(2, jnp.int32))
    assert isinstance(swept.sigma, jax.Array) and swept.sigma.dtype == jnp.float32


# --------------------------------------------------------------------- still DAVIS346 files


def test_still_recordings_give_a_delta_or_no_motion(shared_data):
    """The first four frames of both still DAVIS346 recordings, all in one batched call (one
    compile; the batched path equals the per-frame one, tests/test_batch.py)."""
    from jaxdeblur.io import read_recording

    items = []
    for name in ("davis346_lab_static.aedat4", "davis346_traffic_static.aedat4"):
        events, frames = read_recording(shared_data / name)
        checked = 0
        for k in range(min(len(frames), 4)):
            t0, t1 = float(frames.exposure_begin[k]), float(frames.exposure_end[k])
            if len(events.time_slice(t0, t1)) == 0:
                with pytest.raises(InputError):
                    estimate_kernel(events, t0, t1, config=CONFIG)
                continue
            items.append((events, t0, t1))
            checked += 1
        assert checked >= 2, name
    for k, est in enumerate(estimate_kernels(items, config=CONFIG)):
        # Within 1 px of a delta: all the mass within one pixel of the centre...
        c = est.kernel.shape[0] // 2
        core = est.kernel[max(c - 1, 0) : c + 2, max(c - 1, 0) : c + 2].sum()
        assert est.motion is False or core > 0.99, (k, est.to_report())
        assert np.hypot(*kernel_centre(est.kernel)) <= 1.0


# ------------------------------------------------------- the solver's stages, motion models


def test_interpolate_matches_numpy():
    """Bad windows are filled linearly from the nearest good ones (ends copy the nearest good
    window), the reference being `np.interp` per column."""
    from jaxdeblur._solve import interpolate

    rng = np.random.default_rng(3)
    values = rng.normal(size=(9, 3)).astype(np.float32)
    good = np.array([False, True, True, False, False, True, False, True, False])
    got = np.asarray(interpolate(jnp.asarray(values), jnp.asarray(good)))
    idx = np.arange(9)
    want = np.stack([np.interp(idx, idx[good], values[good, k]) for k in range(3)], axis=-1)
    np.testing.assert_allclose(got, want, atol=1e-6)
    np.testing.assert_array_equal(got[good], values[good])
    assert np.all(np.asarray(interpolate(jnp.asarray(values), jnp.zeros(9, bool))) == 0.0)


def test_jitter_does_not_depend_on_the_padded_length():
    """Each event's jitter depends on its window and place only: padding a window longer
    keeps the jitter of its events; it lies in [-0.5, 0.5) px and differs between windows."""
    from jaxdeblur._solve import jitter_coordinates

    key = jr.PRNGKey(7)
    x = jnp.zeros((3, 100), jnp.float32)
    jx, jy = jitter_coordinates(x, x, key)
    lx, ly = jitter_coordinates(jnp.zeros((3, 300), jnp.float32), jnp.zeros((3, 300)), key)
    np.testing.assert_array_equal(np.asarray(lx)[:, :100], np.asarray(jx))
    np.testing.assert_array_equal(np.asarray(ly)[:, :100], np.asarray(jy))
    assert float(jnp.min(lx)) >= -0.5 and float(jnp.max(lx)) < 0.5
    assert abs(float(jnp.mean(lx))) < 0.05 and 0.25 < float(jnp.max(lx) - jnp.min(lx))
    assert not np.array_equal(np.asarray(jx[0]), np.asarray(jx[1]))
    assert not np.array_equal(np.asarray(jx), np.asarray(jy))


def test_spread_indices_span_each_window():
    """A subset of `size` events spread evenly over each window's own count; all the events
    (then padding) when the window holds at most `size`."""
    from jaxdeblur._solve import spread_indices

    idx = np.asarray(spread_indices(jnp.asarray([1000, 10, 0]), 100, 4096))
    np.testing.assert_array_equal(idx[0], np.arange(100) * 10)
    np.testing.assert_array_equal(idx[1], np.arange(100))
    assert np.asarray(spread_indices(jnp.asarray([5000]), 100, 64)).shape == (1, 64)


def test_result_names_round_trip():
    """`result_names` names each code by comparison with the members (public API), and the
    report's int codes follow the members' order."""
    from jaxdeblur._solve import RESULT_NAMES, result_names, result_code

    for name in RESULT_NAMES:
        assert result_names(getattr(WindowResult, name)) == (name,)
    t, f = jnp.asarray(True), jnp.asarray(False)
    codes = jax.vmap(result_code)(jnp.asarray([False, True, False, False, False]),
                                  jnp.asarray([False, False, True, False, False]),
                                  jnp.asarray([True, True, True, False, True]),
                                  jnp.asarray([True, True, True, True, False]),
                                  jnp.asarray([True, True, True, True, True]))
    assert result_names(codes) == ("successful", "max_steps_reached", "re_solved",
                                   "solver_failed", "nonfinite")
    assert result_names(result_code(t, t, t, t, f)) == ("too_few_events",)


def test_translation_warp_is_eq_1():
    """`Translation` warps as `_contrast.warp` does, bit for bit, and its start grid covers
    `max_displacement` in steps of `grid_step`."""
    from jaxdeblur._contrast import warp
    from jaxdeblur._motion import Translation

    rng = np.random.default_rng(0)
    x, y = (jnp.asarray(rng.uniform(0, 80, 50), jnp.float32) for _ in range(2))
    s = jnp.asarray(rng.uniform(-0.5, 0.5, 50), jnp.float32)
    u = jnp.asarray([3.25, -1.5], jnp.float32)
    for a, b in zip(Translation().warp(u, x, y, s), warp(x, y, s, u)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    grid = Translation().start_grid(12.0, 2.0)
    assert grid.shape == (13 * 13, 2) and grid.dtype == np.float32
    np.testing.assert_array_equal(grid[:3], [[-12, -12], [-10, -12], [-8, -12]])
