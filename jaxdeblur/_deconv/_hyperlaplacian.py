"""Krishnan and Fergus (NIPS 2009): fast hyper-Laplacian deconvolution, unknown boundary.

Objective, on the enlarged latent grid of `_fft.py`:
`1/2 ||M (k * l) - b||^2 + lam sum_{d in dx, dy} sum_x |D_d l|_x^alpha`.
Half-quadratic splitting adds `w_d ~ D_d l` with penalty `beta/2 ||w_d - D_d l||^2` (relative to
the prior) and raises `beta` by `beta_rate` over `continuation_steps` steps (the paper: from 1
by 2 sqrt 2, six steps up to 181). Each inner iteration is a per-pixel w-step (the
`|w|^alpha + beta/2 (w - v)^2` minimiser, by Newton from `v` then compared with `w = 0`) and a
closed-form x-step in the Fourier domain. The frame mask breaks that closed form, so the x-step
is a few warm-started preconditioned CG steps on the masked normal equations, with the
unmasked closed form as preconditioner (`_linalg.pcg_fourier`, one FFT pair per step).
"""

from collections.abc import Callable
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import _fft, _linalg, _noise
from ._config import as_optional_scalar, as_scalar
from ._method import AbstractDeconvolver


class HyperLaplacian(AbstractDeconvolver):
    """Krishnan and Fergus's hyper-Laplacian deconvolution:
    `deconvolve(..., method=HyperLaplacian(...))`.

    Attributes:
        lam: prior weight (data weight 1/2); `None` sets it from the frame's noise. The
            paper's `lambda` is `1 / lam` in this scaling.
        alpha: exponent of the gradient prior (paper: 2/3 or 1/2; 0.8 here:
            docs/calibration.md#hyper-laplacian-settings).
        beta0: first splitting weight (relative to the prior).
        beta_rate: factor between continuation steps.
        continuation_steps: number of `beta` values (static; the paper's 6 reach 181, the
            default 8 reach 1448: docs/calibration.md#hyper-laplacian-settings).
        inner_iterations: w-step / x-step pairs per `beta` (static).
        cg_iterations: preconditioned CG steps per x-step (static). The masked x-step is
            ill-conditioned where the kernel's spectrum is small (a wave path's near-straight
            stretch), so it needs more steps than the paper's 3 (docs/calibration.md#hyper-laplacian-settings).

    `HyperLaplacianConfig` is the same class under its compatibility name.
    """

    name: ClassVar[str] = "hyperlaplacian"
    lam: Float[Array, ""] | None = eqx.field(default=None, converter=as_optional_scalar)
    alpha: Float[Array, ""] = eqx.field(default=0.8, converter=as_scalar)
    beta0: Float[Array, ""] = eqx.field(default=1.0, converter=as_scalar)
    beta_rate: Float[Array, ""] = eqx.field(default=2.0 * 2.0**0.5, converter=as_scalar)
    continuation_steps: int = eqx.field(default=8, static=True)
    inner_iterations: int = eqx.field(default=2, static=True)
    cg_iterations: int = eqx.field(default=8, static=True)

    def resolve(self, noise: Callable[[], float]) -> "HyperLaplacian":
        """`lam` left `None` set from the frame's noise (`_noise.HL_LAM`)."""
        return _noise.with_lam(self, noise, _noise.HL_LAM)

    def solve(self, image: Float[Array, "h w"], kernel: Float[Array, "k k"]) -> Float[Array, "h w"]:
        return hyper_laplacian(image, kernel, self)


HyperLaplacianConfig = HyperLaplacian  # the compatibility name


def shrink(v: Float[Array, "*s"], beta, alpha, newton_steps: int = 4) -> Float[Array, "*s"]:
    """Per-pixel `argmin_w |w|^alpha + beta/2 (w - v)^2`, `0 < alpha < 1`.

    The non-zero candidate is the largest root of `alpha |w|^(alpha-1) + beta (|w| - |v|) = 0`
    on `(0, |v|]`; that function is convex there, so Newton from `|v|` decreases monotonically
    onto it when it exists. It is then kept only if it beats `w = 0` (whose cost is
    `beta/2 v^2`).
    """
    a = jnp.abs(v)
    tiny = 1e-8

    def step(_, w):
        # w^(alpha-1) by exp/log (the CPU's pow is several times slower).
        pw = jnp.exp((alpha - 1.0) * jnp.log(w))
        g = alpha * pw + beta * (w - a)
        dg = alpha * (alpha - 1.0) * pw / w + beta
        return jnp.clip(w - g / jnp.where(dg > 0, dg, 1.0), tiny, jnp.maximum(a, tiny))

    w = jax.lax.fori_loop(0, newton_steps, step, jnp.maximum(a, tiny))
    keep = jnp.exp(alpha * jnp.log(w)) + 0.5 * beta * (w - a) ** 2 < 0.5 * beta * a**2
    return jnp.where(keep, jnp.sign(v) * w, 0.0)


def hyper_laplacian(
    y: Float[Array, "h w"], kernel: Float[Array, "k k"], cfg: HyperLaplacian
) -> Float[Array, "h w"]:
    """Deconvolved frame of one channel, clipped to `[0, 1]`; `cfg.lam` resolved."""
    geom, otf, mask = _fft.problem(y, kernel)
    data = 1.0 / cfg.lam
    h2 = jnp.abs(otf) ** 2
    d2 = _fft.derivative_otf(geom.latent)
    weights = _linalg.rfft_weights(geom.latent)
    data_c = jnp.asarray(data, otf.dtype)  # the real weight, as the spectra's complex dtype
    b = data_c * jnp.conj(otf) * jnp.fft.rfft2(_fft.embed(y, geom))
    # Start: the closed form (beta0 Tikhonov) on the smoothly extended frame.
    xf0 = (
        data_c
        * jnp.conj(otf)
        * jnp.fft.rfft2(_fft.periodic_fill(y, geom))
        / jnp.asarray(data * h2 + cfg.beta0 * d2, otf.dtype)
    )

    def inner(beta, xf):
        x = jnp.fft.irfft2(xf, s=geom.latent)
        wx = shrink(_linalg.dx(x), beta, cfg.alpha)
        wy = shrink(_linalg.dy(x), beta, cfg.alpha)
        rhs = b + jnp.asarray(beta, otf.dtype) * jnp.fft.rfft2(_linalg.dx_t(wx) + _linalg.dy_t(wy))

        def apply_a(pf):
            blurred = jnp.fft.irfft2(otf * pf, s=geom.latent)
            return data_c * jnp.conj(otf) * jnp.fft.rfft2(mask * blurred) + jnp.asarray(beta * d2, pf.dtype) * pf

        inv_precond = 1.0 / (data * h2 + beta * d2)
        return _linalg.pcg_fourier(apply_a, rhs, xf, inv_precond, weights, cfg.cg_iterations)

    def outer(i, xf):
        beta = cfg.beta0 * cfg.beta_rate**i
        return jax.lax.fori_loop(0, cfg.inner_iterations, lambda _, s: inner(beta, s), xf)

    xf = jax.lax.fori_loop(0, cfg.continuation_steps, outer, xf0)
    x = jnp.fft.irfft2(xf, s=geom.latent)
    return jnp.clip(_fft.crop(x, geom), 0.0, 1.0)
