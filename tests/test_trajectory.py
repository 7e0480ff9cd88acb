"""Velocity fit and integration (eq. 5) against np.polyfit, the dense curve, the midpoint
correction, and the kernel rasteriser's docs/contract.md conventions."""

import jax
import numpy as np
import pytest
import scipy.signal

from jaxdeblur._errors import InputError
from jaxdeblur._kernel import rasterise_kernel
from jaxdeblur._trajectory import (
    dense_trajectory,
    interval_displacements,
    point_velocities,
    quadratic_coefficients,
    regression_factor,
    taper_weights,
)

D = 0.005  # s


def _polyfit_reference(v, spacing):
    """Eq. 5 by np.polyfit: a quadratic through 3 samples (one-sided at the ends, lower degree
    for N < 3), integrated with np.polyint over each interval."""
    n = len(v)
    t = (np.arange(n) + 0.5) * spacing
    d = np.zeros((n, 2))
    for i in range(n):
        if n == 1:
            idx = [0]
        elif n == 2:
            idx = [0, 1]
        else:
            c = min(max(i, 1), n - 2)
            idx = [c - 1, c, c + 1]
        deg = len(idx) - 1
        for k in range(2):
            poly = np.polyint(np.polyfit(t[idx], v[idx, k], deg))
            d[i, k] = np.polyval(poly, (i + 1) * spacing) - np.polyval(poly, i * spacing)
    return d


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7])
def test_interval_displacements_match_polyfit(n):
    rng = np.random.default_rng(n)
    v = rng.normal(0, 800, (n, 2))
    got = np.asarray(jax.jit(interval_displacements)(v, D), np.float64)
    np.testing.assert_allclose(got, _polyfit_reference(v, D), rtol=1e-5, atol=1e-6)


def test_closed_form_of_eq5():
    v = np.array([[100.0, 0.0], [250.0, -40.0], [300.0, 10.0], [320.0, 60.0], [200.0, 90.0]])
    d = np.asarray(interval_displacements(v, D), np.float64)
    np.testing.assert_allclose(d[2], D * (v[1] + 22 * v[2] + v[3]) / 24, rtol=1e-6)
    np.testing.assert_allclose(d[0], D * (25 * v[0] - 2 * v[1] + v[2]) / 24, rtol=1e-6)
    np.testing.assert_allclose(d[-1], D * (25 * v[-1] - 2 * v[-2] + v[-3]) / 24, rtol=1e-6)


def test_quadratic_coefficients_reproduce_the_samples():
    rng = np.random.default_rng(0)
    v = rng.normal(0, 500, (6, 2))
    a, b, c = (np.asarray(z, np.float64) for z in quadratic_coefficients(v))
    np.testing.assert_allclose(a, v, rtol=1e-6)
    # Interior fit through the neighbours at tau = -1, +1.
    np.testing.assert_allclose(a[1:-1] - b[1:-1] + c[1:-1], v[:-2], rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(a[1:-1] + b[1:-1] + c[1:-1], v[2:], rtol=1e-5, atol=1e-3)
    # One-sided ends: tau = 1, 2 (first) and -1, -2 (last).
    np.testing.assert_allclose(a[0] + 2 * b[0] + 4 * c[0], v[2], rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(a[-1] - 2 * b[-1] + 4 * c[-1], v[-3], rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("n", [3, 4])
def test_dense_trajectory_is_zero_at_mid_exposure_and_integrates_eq5(n):
    rng = np.random.default_rng(10 + n)
    v = rng.normal(0, 800, (n, 2))
    S = 64
    times, disp = (np.asarray(a, np.float64) for a in dense_trajectory(v, D, samples_per_interval=S))
    assert times.shape == (n * S + 1,) and disp.shape == (n * S + 1, 2)
    np.testing.assert_allclose(times[[0, -1]], [0.0, n * D], atol=1e-9)
    # Zero at t_mid (a sample for even N; interpolated between two for odd N).
    mid = np.array([np.interp(n * D / 2, times, disp[:, k]) for k in range(2)])
    np.testing.assert_allclose(mid, 0.0, atol=2e-3 if n % 2 else 1e-4)
    # Interval ends differ by eq. 5's displacements.
    d = np.asarray(interval_displacements(v, D), np.float64)
    np.testing.assert_allclose(np.diff(disp[::S], axis=0), d, rtol=1e-4, atol=1e-4)
    # Its time derivative is the fitted velocity (central differences inside intervals).
    a, b, c = (np.asarray(z, np.float64) for z in quadratic_coefficients(v))
    k, j = 1, S // 2  # interval 1, tau = 0
    slope = (disp[k * S + j + 1] - disp[k * S + j - 1]) / (2 * D / S)
    np.testing.assert_allclose(slope, a[k], rtol=1e-3, atol=0.5)


def test_zero_motion_gives_a_delta_kernel():
    times, disp = dense_trajectory(np.zeros((5, 2)), D, samples_per_interval=8)
    k = rasterise_kernel(np.asarray(disp))
    assert k.shape == (3, 3) and k.dtype == np.float32
    assert k[1, 1] == pytest.approx(1.0) and k.sum() == pytest.approx(1.0)


@pytest.mark.parametrize("taper", ["none", "triangle", "hann"])
def test_point_velocities_undo_the_regression_bias_of_a_window(taper):
    """Motion with a quadratic velocity (cubic position): the (weighted) least-squares slope
    over each window is v(t_i) + kappa v'' T^2 exactly; the correction recovers v(t_i)."""
    n, ratio = 6, 1.5
    T = ratio * D
    tc = (np.arange(n) + 0.5) * D
    coef = np.array([[3e6, -1.0e4, 400.0], [-2e6, 5e3, -300.0]])  # v(t) = c0 t^2 + c1 t + c2

    def pos(t, k):
        c0, c1, c2 = coef[k]
        return c0 * t**3 / 3 + c1 * t**2 / 2 + c2 * t

    ss = np.linspace(-0.5, 0.5, 2001)
    w = np.asarray(taper_weights(ss, taper), np.float64)
    slopes = np.zeros((n, 2))
    for i, t in enumerate(tc):
        for k in range(2):
            slopes[i, k] = np.polyfit(ss * T, pos(t + ss * T, k), 1, w=np.sqrt(w))[0]
    truth = np.stack([np.polyval(coef[k], tc) for k in range(2)], axis=-1)
    v2 = 2 * coef[:, 0]  # v''
    np.testing.assert_allclose(slopes - truth, np.broadcast_to(regression_factor(taper) * v2 * T**2,
                                                              (n, 2)), rtol=2e-3)
    got = np.asarray(point_velocities(slopes, ratio, taper=taper), np.float64)
    np.testing.assert_allclose(got, truth, rtol=1e-4, atol=1e-2)


def test_point_velocities_extend_the_ends_along_the_turn():
    """The end windows' second difference comes from one sample beyond each end on the motion
    model: for velocities on a growing spiral turning 30 degrees per window it equals the one
    through the true outer samples; with no turn it is the cubic extrapolation."""
    i = np.arange(-1.0, 9.0)  # samples -1 and 8 lie outside the 8 windows
    th = np.radians(30.0) * i
    v = (100.0 + 20.0 * i)[:, None] * np.stack([np.cos(th), np.sin(th)], -1)
    ratio, kappa = 1.25, regression_factor("hann")
    want = v[1:-1] - kappa * ratio**2 * (v[:-2] - 2 * v[1:-1] + v[2:])
    c = np.cos(np.radians(30.0))
    got = np.asarray(point_velocities(v[1:-1], ratio, taper="hann", cos_turn=(c, c)))
    np.testing.assert_allclose(got, want, rtol=1e-9)
    cubic = np.stack([i**3 - 2 * i, 4 - i**2 + 0.5 * i**3], -1)
    want = cubic[1:-1] - kappa * ratio**2 * (cubic[:-2] - 2 * cubic[1:-1] + cubic[2:])
    np.testing.assert_allclose(np.asarray(point_velocities(cubic[1:-1], ratio, taper="hann")),
                               want, rtol=1e-9, atol=1e-9)


def test_kernel_conventions_shift():
    """Constant displacement (dx, dy) = (3, -2): K[c + dy, c + dx] = 1, and blurring moves
    content from x to x + d (docs/contract.md blur model with scipy.signal.convolve2d)."""
    k = rasterise_kernel(np.array([[3.0, -2.0]]))
    c = k.shape[0] // 2
    assert k.shape[0] % 2 == 1 and k[c - 2, c + 3] == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    sharp = rng.uniform(size=(30, 40))
    blurred = scipy.signal.convolve2d(sharp, k, mode="same")
    np.testing.assert_allclose(blurred[10:20, 10:20], sharp[12:22, 7:17], atol=1e-6)


def test_kernel_of_a_uniform_segment():
    """Equal time steps along a straight path: mass uniform along it, centred, sums to 1."""
    m = 201
    d = np.stack([np.linspace(-5, 5, m), np.zeros(m)], axis=-1)
    k = rasterise_kernel(d)
    c = k.shape[0] // 2
    assert k.min() >= 0 and k.sum() == pytest.approx(1.0, abs=1e-6)
    row = k[c]
    np.testing.assert_allclose(row.sum(), 1.0, atol=1e-6)
    np.testing.assert_allclose(row[c - 4 : c + 5], 0.1, atol=2e-3)  # 10 px long, 0.1 per px
    np.testing.assert_allclose(row[[c - 5, c + 5]], 0.05, atol=2e-3)  # half pixels at the ends
    cx = (k.sum(0) * (np.arange(k.shape[1]) - c)).sum()
    assert abs(cx) < 1e-6


def test_kernel_subpixel_weights_and_size():
    k = rasterise_kernel(np.array([[0.25, 0.5]]))
    c = k.shape[0] // 2
    np.testing.assert_allclose(k[c : c + 2, c : c + 2], [[0.375, 0.125], [0.375, 0.125]], atol=1e-6)
    k9 = rasterise_kernel(np.array([[0.0, 0.0], [1.0, 1.0]]), size=9)
    assert k9.shape == (9, 9) and k9.sum() == pytest.approx(1.0)
    with pytest.raises(InputError, match="odd"):
        rasterise_kernel(np.zeros((2, 2)), size=8)
    with pytest.raises(InputError, match="NaN"):
        rasterise_kernel(np.array([[np.nan, 0.0]]))
