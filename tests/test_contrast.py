"""Contrast core: IWE against numpy, the hand-written adjoints against autodiff and finite
differences, objectives, warp convention, the integer-coordinate cusp, the correlation start."""

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
import scipy.ndimage

from helpers.reference import loss_reference, splat_bilinear_reference
from jaxdeblur import _contrast as C

W, H = 48, 36


def _events(n=3000, seed=0, u=(3.0, -1.5), npts=150):
    """Points of a random scene translating by `u` px over a window (s in [-1/2, 1/2]):
    event k of point j is at round(P_j + s_k u) (integer pixels, as a sensor reports)."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform([6, 6], [W - 6, H - 6], (npts, 2))
    j = rng.integers(0, npts, n)
    s = rng.uniform(-0.5, 0.5, n)
    pos = np.round(pts[j] + s[:, None] * np.asarray(u))
    pol = np.where(j % 2 == 0, 1.0, -1.0)
    return pos[:, 0], pos[:, 1], s, pol


def _np_bilinear(xc, yc, w, h, wd):
    img = np.zeros((h, wd))
    x0 = np.floor(xc).astype(int)
    y0 = np.floor(yc).astype(int)
    fx, fy = xc - x0, yc - y0
    ok = (x0 >= 0) & (x0 <= wd - 2) & (y0 >= 0) & (y0 <= h - 2)
    for dy, dx, wt in ((0, 0, (1 - fx) * (1 - fy)), (0, 1, fx * (1 - fy)), (1, 0, (1 - fx) * fy),
                       (1, 1, fx * fy)):
        np.add.at(img, (y0[ok] + dy, x0[ok] + dx), (w * wt)[ok])
    return img


@pytest.fixture(scope="module")
def canvas():
    return C.make_canvas((W, H), margin=4.0)


def test_splat_matches_numpy_add_at():
    rng = np.random.default_rng(1)
    xc = rng.uniform(-2, 30, 500)  # some events off the canvas on purpose
    yc = rng.uniform(-2, 22, 500)
    w = rng.normal(size=500)
    splat = jax.jit(C.splat_bilinear, static_argnums=(3, 4))
    got = np.asarray(splat(*(jnp.asarray(a, jnp.float32) for a in (xc, yc, w)), 20, 28))
    ref = _np_bilinear(xc, yc, w, 20, 28)
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5)
    inside = (xc >= 0) & (xc < 27) & (yc >= 0) & (yc < 19)
    # Mass: the weights of the events on the canvas, and nothing else.
    np.testing.assert_allclose(got.sum(), w[inside].sum(), rtol=1e-5)


def test_splat_adjoint_matches_autodiff():
    rng = np.random.default_rng(2)
    xc, yc = (jnp.asarray(rng.uniform(1, 18, 400), jnp.float32) for _ in range(2))
    w = jnp.asarray(rng.normal(size=400), jnp.float32)
    g = jnp.asarray(rng.normal(size=(20, 20)), jnp.float32)

    def f(fn, a, b, c):
        return jnp.vdot(g, fn(a, b, c, 20, 20))

    got = jax.jit(jax.grad(lambda a, b, c: f(C.splat_bilinear, a, b, c), argnums=(0, 1, 2)))(
        xc, yc, w
    )
    ref = jax.jit(
        jax.grad(lambda a, b, c: f(splat_bilinear_reference, a, b, c), argnums=(0, 1, 2))
    )(xc, yc, w)
    for a, b in zip(got, ref):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("objective", C.OBJECTIVES)
def test_fused_objective_matches_direct_form(canvas, objective):
    x, y, s, p = (jnp.asarray(a, jnp.float32) for a in _events())
    x = x + 0.3
    u = jnp.array([2.2, -0.7], jnp.float32)
    sigma = jnp.float32(1.1)

    def fused(u, sigma):
        return C.loss(u, x, y, s, p, sigma, canvas, radius=3, objective=objective)

    def direct(u, sigma):
        return loss_reference(u, x, y, s, p, sigma, canvas, radius=3, objective=objective)

    np.testing.assert_allclose(jax.jit(fused)(u, sigma), jax.jit(direct)(u, sigma), rtol=1e-5)
    ga = jax.jit(jax.grad(fused, argnums=(0, 1)))(u, sigma)
    gb = jax.jit(jax.grad(direct, argnums=(0, 1)))(u, sigma)
    for a, b in zip(ga, gb):
        np.testing.assert_allclose(a, b, rtol=2e-4, atol=1e-7)


@pytest.mark.parametrize("objective", C.OBJECTIVES)
def test_fov_tapered_objective_matches_direct_form(canvas, objective):
    """With the field-of-view taper the fused loss and its gradients still equal the direct
    form's (the weights depend on the warped positions, so on `u`)."""
    x, y, s, p = (jnp.asarray(a, jnp.float32) for a in _events())
    u = jnp.array([2.2, -0.7], jnp.float32)

    def fused(u):
        return C.loss(u, x, y, s, p, 1.0, canvas, radius=3, objective=objective, fov_taper=6.0)

    def direct(u):
        return loss_reference(
            u, x, y, s, p, 1.0, canvas, radius=3, objective=objective, fov_taper=6.0
        )

    np.testing.assert_allclose(jax.jit(fused)(u), jax.jit(direct)(u), rtol=1e-5)
    np.testing.assert_allclose(
        jax.jit(jax.grad(fused))(u), jax.jit(jax.grad(direct))(u), rtol=2e-4, atol=1e-7
    )
    # It changes the objective (events near the border count less) ...
    plain = C.loss(u, x, y, s, p, 1.0, canvas, radius=3, objective=objective)
    assert abs(float(plain) - float(fused(u))) > 1e-3 * abs(float(plain))


def test_fov_weights_against_numpy():
    xw = np.array([-0.5, 0.0, 3.5, 7.5, 20.0, 47.5, 47.0], np.float32)
    yw = np.full_like(xw, 18.0)
    got = np.asarray(C.fov_weights(jnp.asarray(xw), jnp.asarray(yw), (W, H), 8.0))
    d = np.minimum(xw + 0.5, W - 0.5 - xw)  # distance to the nearer vertical border
    t = np.clip(d / 8.0, 0, 1)
    ref = t * t * (3 - 2 * t)
    np.testing.assert_allclose(got, ref, atol=1e-6)
    assert got[0] == 0.0 and got[4] == 1.0


def test_direct_form_matches_numpy_variance(canvas):
    """The reference itself: variance of the Gaussian-smoothed np.add.at IWE (scipy)."""
    x, y, s, p = _events(seed=3)
    u = np.array([1.7, 0.9])
    xw, yw = x - s * u[0], y - s * u[1]
    img = _np_bilinear(xw + canvas.pad, yw + canvas.pad, p, canvas.height, canvas.width)
    taps = np.exp(-0.5 * (np.arange(-3, 4) / 1.0) ** 2)
    taps /= taps.sum()
    sm = scipy.ndimage.correlate1d(img, taps, axis=1, mode="constant")
    sm = scipy.ndimage.correlate1d(sm, taps, axis=0, mode="constant")
    ref = -np.sum((sm - sm.mean()) ** 2) / np.sum(p * p)
    loss = jax.jit(lambda *a: C.loss(*a, 1.0, canvas, radius=3))
    got = loss(jnp.asarray(u, jnp.float32), *(jnp.asarray(a, jnp.float32) for a in (x, y, s, p)))
    np.testing.assert_allclose(got, ref, rtol=1e-5)


@pytest.mark.parametrize("objective", C.OBJECTIVES)
def test_gradient_matches_finite_differences_float64(canvas, objective):
    with jax.enable_x64(True):
        x, y, s, p = (jnp.asarray(a, jnp.float64) for a in _events(seed=4))
        x = x + jr.uniform(jr.PRNGKey(0), x.shape, jnp.float64, -0.5, 0.5)
        y = y + jr.uniform(jr.PRNGKey(1), y.shape, jnp.float64, -0.5, 0.5)

        @jax.jit
        def f(u, sigma):
            return C.loss(u, x, y, s, p, sigma, canvas, radius=3, objective=objective)

        u = jnp.array([2.3, -1.1])
        sigma = jnp.float64(1.2)
        gu, gs = jax.jit(jax.grad(f, argnums=(0, 1)))(u, sigma)
        h = 1e-5
        for k in range(2):
            e = jnp.zeros(2).at[k].set(h)
            fd = (f(u + e, sigma) - f(u - e, sigma)) / (2 * h)
            np.testing.assert_allclose(gu[k], fd, rtol=1e-5)
        fd = (f(u, sigma + h) - f(u, sigma - h)) / (2 * h)
        np.testing.assert_allclose(gs, fd, rtol=1e-5)
        assert gu.dtype == jnp.float64


def test_warp_convention_true_displacement_has_the_most_contrast(canvas):
    """Content velocity convention: the scene moves by +u over the window, so warping with
    x' = x - s u (eq. 1) aligns the events; perturbed displacements align them less."""
    u_true = np.array([3.0, -1.5])
    x, y, s, p = (jnp.asarray(a, jnp.float32) for a in _events(n=6000, u=u_true))
    f = jax.jit(lambda u: C.loss(u, x, y, s, p, 1.0, canvas, radius=3))
    best = float(f(jnp.asarray(u_true, jnp.float32)))
    for du in ((1, 0), (-1, 0), (0, 1), (0, -1), (0.5, 0.5)):
        assert float(f(jnp.asarray(u_true + np.asarray(du), jnp.float32))) > best
    # The opposite sign (the other convention) is far worse.
    assert float(f(jnp.asarray(-u_true, jnp.float32))) > best + 0.2 * abs(best)


def test_jitter_removes_the_cusp_at_zero_displacement(canvas):
    """docs/algorithms.md trap: integer event coordinates make the variance jump at exactly zero
    displacement along an axis. Motion with a small y component: without jitter the best y
    on a fine scan sits at 0.00; with seeded sub-pixel jitter it moves to the truth."""
    u_true = np.array([3.0, 0.6])
    x, y, s, p = (jnp.asarray(a, jnp.float32) for a in _events(n=8000, u=u_true, npts=300))
    xj = x + jr.uniform(jr.PRNGKey(0), x.shape, jnp.float32, -0.5, 0.5)
    yj = y + jr.uniform(jr.PRNGKey(1), y.shape, jnp.float32, -0.5, 0.5)
    ys = jnp.linspace(-0.3, 1.2, 61)
    cands = jnp.stack([jnp.full_like(ys, u_true[0]), ys], axis=-1)

    @jax.jit
    def scan(xx, yy):
        f = jax.vmap(lambda u: C.loss(u, xx, yy, s, p, 1.0, canvas, radius=3))
        return ys[jnp.argmin(f(cands))]

    assert abs(float(scan(x, y))) < 0.03  # the trap, reproduced
    assert abs(float(scan(xj, yj)) - u_true[1]) < 0.15


def test_half_window_correlation_finds_the_displacement():
    u_true = np.array([6.0, -4.0])
    x, y, s, p = (jnp.asarray(a, jnp.float32) for a in _events(n=8000, u=u_true, npts=300))
    x = x + jr.uniform(jr.PRNGKey(0), x.shape, jnp.float32, -0.5, 0.5)
    y = y + jr.uniform(jr.PRNGKey(1), y.shape, jnp.float32, -0.5, 0.5)
    cv = C.make_canvas((W, H), margin=10.0, scale=2)
    corr = jax.jit(
        lambda *a: C.half_window_correlation(*a, 2.0, cv, radius=3, max_displacement=16.0)
    )
    u, gain = corr(x, y, s, p)
    np.testing.assert_allclose(np.asarray(u), u_true, atol=1.0)
    assert float(gain) > 0.1
    # A still scene: the best displacement is zero and the gain over it is nil.
    x0, y0, s0, p0 = (jnp.asarray(a, jnp.float32) for a in _events(n=8000, u=(0, 0), npts=300))
    x0 = x0 + jr.uniform(jr.PRNGKey(2), x0.shape, jnp.float32, -0.5, 0.5)
    y0 = y0 + jr.uniform(jr.PRNGKey(3), y0.shape, jnp.float32, -0.5, 0.5)
    u0, gain0 = corr(x0, y0, s0, p0)
    np.testing.assert_allclose(np.asarray(u0), 0.0, atol=0.5)
    assert float(gain0) < 1e-3
