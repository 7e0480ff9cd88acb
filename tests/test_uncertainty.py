"""A kernel known only as draws (`_uncertainty.py`, `deconvolve(..., kernel_samples=)`): Cho's
expected misfit against numpy, the draws against the covariances they stand for, and that they
keep a wrong kernel's restoration above its input where plain Cho falls below."""

import types

import numpy as np
import pytest

import jaxdeblur as jd
from jaxdeblur._deconv._cho import uncertain_blur
from jaxdeblur._errors import InputError
from jaxdeblur._estimate import Trajectory
from jaxdeblur._kernel import rasterise_kernel
from jaxdeblur._uncertainty import (LENGTH_NODES, KernelUncertainty, estimate_uncertainty, length_covariance,
                                    sensor_halves, split_half_errors)


def test_uncertain_blur_is_the_draws_mean_otf_and_its_variance():
    rng = np.random.default_rng(0)
    draws = rng.random((6, 5, 5)).astype(np.float32)
    draws /= draws.sum(axis=(1, 2), keepdims=True)
    op = uncertain_blur(draws, (16, 20))
    ref = []
    for k in draws:
        padded = np.zeros((16, 20))
        padded[:5, :5] = k
        ref.append(np.fft.rfft2(np.roll(padded, (-2, -2), axis=(0, 1))))
    ref = np.stack(ref)
    np.testing.assert_allclose(np.asarray(op.otf), ref.mean(0), atol=1e-6)
    np.testing.assert_allclose(np.asarray(op.variance), np.var(ref, axis=0), atol=1e-6)  # E|K - E K|^2


@pytest.fixture(scope="module")
def scene():
    return jd.simulate("camera", "circle", blur_length=30.0, seed=5)


def test_draws_keep_a_too_long_kernels_restoration_above_the_input_and_identical_draws_are_plain_cho(scene):
    """Cho with the true trajectory 25 % too long falls below the input; with draws of that
    trajectory's length uncertain by 25 % it restores above the input. Draws that are all one
    kernel give plain Cho. (Every solve here on one grid, two compiled programs.)"""
    t = np.linspace(scene.t_begin, scene.t_end, 2049)
    d = scene.displacement(t) - scene.displacement(np.array([0.5 * (scene.t_begin + scene.t_end)]))
    frame = scene.blurred
    p_in = jd.psnr(scene.sharp, frame)
    mean, draws = KernelUncertainty(1.25 * d, np.zeros((1, len(d), 2)), 0.25).kernels()
    wrong = rasterise_kernel(1.25 * d)
    wrong = np.pad(wrong, (mean.shape[0] - wrong.shape[0]) // 2)  # the same PSF on the draws' grid
    plain = np.asarray(jd.deconvolve(frame, wrong))
    assert jd.psnr(scene.sharp, plain) < p_in - 1.5  # measured -2.32 dB
    safe = np.asarray(jd.deconvolve(frame, mean, kernel_samples=draws))
    assert jd.psnr(scene.sharp, safe) > p_in + 1.0  # measured +2.10 dB
    same = np.asarray(jd.deconvolve(frame, wrong, kernel_samples=np.stack([wrong] * len(draws))))
    np.testing.assert_allclose(same, plain, atol=2e-4)  # measured 1.1e-4: another program's float32 rounding, as batched Cho


def test_draws_stand_for_the_split_half_and_length_covariances():
    rng = np.random.default_rng(2)
    d = np.cumsum(rng.normal(size=(64, 2)), axis=0)
    d -= d[32]
    half = rng.normal(scale=0.3, size=(2, 64, 2))
    e = np.stack([half[0], -half[0], half[1], -half[1]])
    unc = KernelUncertainty(d, e, 0.1, ("left/right", "top/bottom"))
    draws = unc.draws()
    assert draws.shape == (len(LENGTH_NODES) * 4, 64, 2) and unc.n_draws == 20
    err = (draws - d[None]).reshape(-1, 2)
    np.testing.assert_allclose(err.T @ err / len(err), unc.split_half + unc.length, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(unc.length, length_covariance(d, 0.1))
    np.testing.assert_allclose(LENGTH_NODES.mean(), 0.0, atol=1e-15)
    np.testing.assert_allclose(np.mean(LENGTH_NODES**2), 1.0)
    mean, kernels = unc.kernels()
    assert kernels.shape[0] == 20 and mean.shape == kernels.shape[1:] and mean.shape[0] % 2 == 1
    np.testing.assert_allclose(kernels.sum(axis=(1, 2)), 1.0, atol=1e-5)
    report = unc.to_report()
    assert report["draws"] == 20 and report["rms_px"] == pytest.approx(np.sqrt(np.trace(err.T @ err / len(err))))


def fake_estimate(d, times, motion=True):
    return types.SimpleNamespace(motion=motion, trajectory=Trajectory(times, d))


def test_split_half_errors_are_half_the_halves_difference_either_way():
    t = np.linspace(0.0, 0.04, 101)
    a = np.stack([100 * (t - 0.02), np.zeros_like(t)], 1)
    b = np.stack([120 * (t - 0.02), 40 * (t - 0.02)], 1)
    e, used = split_half_errors([("left/right", fake_estimate(a, t), fake_estimate(b, t)),
                                 ("top/bottom", fake_estimate(b, t), fake_estimate(a, t))], t)
    assert used == ("left/right", "top/bottom") and e.shape == (4, 101, 2)
    np.testing.assert_allclose(e[0], 0.5 * (a - b))
    np.testing.assert_allclose(e[1], -0.5 * (a - b))
    np.testing.assert_allclose(e[2], 0.5 * (b - a))
    # a split whose half shows no motion is replaced by the one that counts; none: zeros
    e, used = split_half_errors([("left/right", fake_estimate(a, t), fake_estimate(b, t)),
                                 ("top/bottom", fake_estimate(a, t), fake_estimate(a, t, motion=False))], t)
    assert used == ("left/right",)
    np.testing.assert_allclose(e[2:], e[:2])
    e, used = split_half_errors([("left/right", fake_estimate(a, t), fake_estimate(a, t, motion=False))], t)
    assert used == () and e.shape == (4, 101, 2) and not e.any()


def test_sensor_halves_split_the_events_by_position(scene):
    ev = scene.events
    (n1, left, right), (n2, top, bottom) = sensor_halves(ev)
    assert (n1, n2) == ("left/right", "top/bottom")
    assert len(left) + len(right) == len(ev) == len(top) + len(bottom)
    assert left.x.max() < ev.width // 2 <= right.x.min() and top.y.max() < ev.height // 2 <= bottom.y.min()
    assert left.sensor_size == ev.sensor_size and np.all(np.diff(left.t) >= 0)


def test_estimate_uncertainty_without_the_split_half_is_the_length_prior_alone():
    """(The split-half errors of a real estimate: tests/test_pipeline.py.)"""
    t = np.linspace(0.0, 0.04, 33)
    d = np.stack([200 * (t - 0.02), 50 * (t - 0.02)], 1)
    est = fake_estimate(d, t)
    unc = estimate_uncertainty(None, 0.0, 0.04, est, config=jd.KernelConfig(), split_half=False, length_fraction=0.1)
    assert unc.n_draws == 5 and unc.splits == () and not unc.perturbations.any()
    np.testing.assert_allclose(unc.draws()[:, -1], d[-1] * (1 + 0.1 * LENGTH_NODES)[:, None])
    with pytest.raises(InputError, match="length uncertainty"):
        estimate_uncertainty(None, 0.0, 0.04, est, config=jd.KernelConfig(), split_half=False, length_fraction=-0.1)


def test_bad_kernel_draws_are_refused(scene):
    k = scene.kernel
    with pytest.raises(InputError, match="only Cho"):
        jd.deconvolve(scene.blurred, k, method="wiener", kernel_samples=[k])
    with pytest.raises(InputError, match=r"kernel_samples\[1\]"):
        jd.deconvolve(scene.blurred, k, kernel_samples=[k, -k])
    with pytest.raises(InputError, match="larger"):
        jd.deconvolve(scene.blurred, np.ones((3, 3)), kernel_samples=[np.pad(k, 40)])
    with pytest.raises(InputError, match="no draws"):
        jd.deconvolve(scene.blurred, k, kernel_samples=[])
