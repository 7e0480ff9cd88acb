"""The trust blend (`_trust.py`): the Gaussian low-pass of the restoration's change against
explicit references, the covariances it is fed, and that it keeps a wrong kernel's restoration
above its input where plain Cho falls below."""

import types

import numpy as np
import pytest
import scipy.ndimage

import jaxdeblur as jd
from jaxdeblur._errors import InputError
from jaxdeblur._estimate import Trajectory
from jaxdeblur._kernel import rasterise_kernel
from jaxdeblur._trust import (estimate_uncertainty, length_covariance, sensor_halves,
                              split_half_covariance, trust_blend)


def test_trust_blend_is_the_identity_without_uncertainty_and_a_gaussian_of_the_change_with_it():
    rng = np.random.default_rng(0)
    frame = rng.random((40, 56)).astype(np.float32)
    # a smooth change: the sampled Gaussian (scipy's) and the FFT's sampled transfer function
    # then agree; on white noise they differ at the highest frequencies
    restored = (frame + scipy.ndimage.gaussian_filter(rng.normal(0.0, 1.0, frame.shape), 1.5)).astype(np.float32)
    np.testing.assert_array_equal(trust_blend(frame, restored, np.zeros((2, 2))), restored)
    # isotropic and axis-aligned: scipy's Gaussian filter of the change, mirrored at the border
    # (its "reflect" is np.pad's "symmetric")
    for sx, sy in ((1.5, 1.5), (2.0, 0.7)):
        ref = frame + scipy.ndimage.gaussian_filter(restored - frame, (sy, sx), mode="reflect", truncate=6.0)
        out = trust_blend(frame, restored, np.diag([sx**2, sy**2]))
        np.testing.assert_allclose(out, ref, atol=2e-3 * np.abs(restored - frame).max())
    # colour frames blend each channel alike
    rgb = np.stack([frame, frame * 0.5, frame * 0.25], -1)
    rgb_restored = np.stack([restored, restored * 0.5, restored * 0.25], -1)
    out = trust_blend(rgb, rgb_restored, np.diag([1.0, 1.0]))
    np.testing.assert_allclose(out[..., 1], trust_blend(frame * 0.5, restored * 0.5, np.diag([1.0, 1.0])), atol=1e-6)


def test_trust_blend_of_a_correlated_covariance_is_the_rotated_gaussian():
    """A covariance along the diagonal: a Gaussian blob (covariance B) comes out as the Gaussian
    of covariance `cov + B` (Gaussians convolve by adding covariances), spread along x = y."""
    yy, xx = np.mgrid[-30:31, -30:31]

    def gaussian(c):
        inv = np.linalg.inv(c)
        g = np.exp(-0.5 * (inv[0, 0] * xx**2 + 2 * inv[0, 1] * xx * yy + inv[1, 1] * yy**2))
        return g / g.sum()

    blob = 2.25 * np.eye(2)
    cov = np.array([[4.0, 3.6], [3.6, 4.0]])
    change = gaussian(blob).astype(np.float32)
    out = trust_blend(np.zeros_like(change), change, cov)
    ref = gaussian(cov + blob)
    np.testing.assert_allclose(out, ref, atol=1e-3 * ref.max())
    assert out[35, 35] > 20 * out[35, 25]  # spread along x = y, not across it


def test_trust_blend_refuses_bad_covariances():
    f = np.zeros((8, 8), np.float32)
    with pytest.raises(InputError, match="positive semi-definite"):
        trust_blend(f, f, np.array([[1.0, 0.0], [0.0, -1.0]]))
    with pytest.raises(InputError, match="covariance"):
        trust_blend(f, f, np.eye(3))
    with pytest.raises(InputError, match="frame"):
        trust_blend(f, np.zeros((8, 9), np.float32), np.eye(2))


def fake_estimate(d, times, motion=True):
    return types.SimpleNamespace(motion=motion, trajectory=Trajectory(times, d))


def test_split_half_covariance_is_a_quarter_of_the_halves_disagreement():
    t = np.linspace(0.0, 0.04, 101)
    a = np.stack([100 * (t - 0.02), np.zeros_like(t)], 1)
    b = np.stack([120 * (t - 0.02), 40 * (t - 0.02)], 1)
    diff = a - b
    expected = diff.T @ diff / len(t) / 4.0
    cov, used = split_half_covariance([("left/right", fake_estimate(a, t), fake_estimate(b, t))], t)
    np.testing.assert_allclose(cov, expected, rtol=1e-12)
    assert used == ("left/right",)
    # a split whose half shows no motion counts for nothing; averaged over the splits that count
    cov, used = split_half_covariance([("left/right", fake_estimate(a, t), fake_estimate(b, t)),
                                       ("top/bottom", fake_estimate(a, t), fake_estimate(a * 0, t, motion=False))], t)
    np.testing.assert_allclose(cov, expected, rtol=1e-12)
    assert used == ("left/right",)
    cov, used = split_half_covariance([("top/bottom", fake_estimate(a, t), fake_estimate(a, t, motion=False))], t)
    assert used == () and not cov.any()


def test_length_covariance_is_the_scaled_trajectorys_error():
    d = np.random.default_rng(1).normal(size=(50, 2))
    err = 0.1 * d  # the trajectory 10 % too long
    np.testing.assert_allclose(length_covariance(d, 0.1), err.T @ err / len(d), rtol=1e-12)


@pytest.fixture(scope="module")
def scene():
    return jd.simulate("camera", "circle", blur_length=30.0, seed=5)


def test_the_blend_lifts_a_too_long_kernels_restoration_to_the_input(scene):
    """Cho with the true trajectory 25 % too long falls 2.3 dB below the input. Blended with the
    covariance of that error it comes back to about the input; the Gaussian phase model
    underrates ringing, and 2.25 times that covariance keeps it above the input. A tiny
    uncertainty leaves the true kernel's restoration within 0.1 dB."""
    t = np.linspace(scene.t_begin, scene.t_end, 2049)
    d = scene.displacement(t) - scene.displacement(np.array([0.5 * (scene.t_begin + scene.t_end)]))
    frame = scene.blurred
    p_in = jd.psnr(scene.sharp, frame)
    wrong = np.clip(np.asarray(jd.deconvolve(frame, rasterise_kernel(1.25 * d))), 0, 1)
    p_wrong = jd.psnr(scene.sharp, wrong)
    assert p_wrong < p_in - 1.5  # measured -2.32 dB
    assert jd.psnr(scene.sharp, trust_blend(frame, wrong, length_covariance(d, 0.25))) > p_wrong + 2.0  # measured -0.06
    assert jd.psnr(scene.sharp, trust_blend(frame, wrong, 2.25 * length_covariance(d, 0.25))) > p_in + 0.5  # measured +0.92
    right = np.clip(np.asarray(jd.deconvolve(frame, scene.kernel)), 0, 1)
    tiny = trust_blend(frame, right, length_covariance(d, 0.005))
    assert jd.psnr(scene.sharp, tiny) > jd.psnr(scene.sharp, right) - 0.1  # measured -0.01


def test_sensor_halves_split_the_events_by_position(scene):
    ev = scene.events
    (n1, left, right), (n2, top, bottom) = sensor_halves(ev)
    assert (n1, n2) == ("left/right", "top/bottom")
    assert len(left) + len(right) == len(ev) == len(top) + len(bottom)
    assert left.x.max() < ev.width // 2 <= right.x.min() and top.y.max() < ev.height // 2 <= bottom.y.min()
    assert left.sensor_size == ev.sensor_size and np.all(np.diff(left.t) >= 0)


def test_split_half_uncertainty_of_a_uniform_blur_is_a_fraction_of_a_pixel(scene):
    """Halves of a translating frame agree (a turning camera's do not: tests/test_field.py)."""
    est = jd.estimate_kernel(scene.events, scene.t_begin, scene.t_end)
    unc = estimate_uncertainty(scene.events, scene.t_begin, scene.t_end, est, config=jd.KernelConfig(),
                               split_half=True, length_fraction=0.1)
    assert unc.splits == ("left/right", "top/bottom")
    assert np.sqrt(np.trace(unc.split_half)) < 0.3  # measured 0.08 px
    np.testing.assert_allclose(unc.length, length_covariance(est.trajectory.displacements, 0.1))
    np.testing.assert_allclose(unc.covariance, unc.split_half + unc.length)
    with pytest.raises(InputError, match="length uncertainty"):
        estimate_uncertainty(scene.events, scene.t_begin, scene.t_end, est, config=jd.KernelConfig(),
                             split_half=False, length_fraction=-0.1)
