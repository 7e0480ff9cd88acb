"""Wiener (Tikhonov-gradient) deconvolution with an unknown boundary.

The estimate minimises `||M (k * l) - b||^2 + lam ||grad l||^2` over the enlarged latent grid
(`_fft.py`), `M` the frame mask. Without `M` it is one division in the Fourier domain. With it,
the blurred values outside the frame are missing data, and the missing-data EM (each step fills
them with the current `k * l`, then takes the closed-form circular solution) decreases the
masked objective monotonically and has the masked solution as its fixed point. It starts from
the frame extended smoothly across the wrap, where a few steps suffice.
"""

from collections.abc import Callable
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Complex, Float

from . import _fft, _linalg, _noise
from ._config import as_optional_scalar
from ._method import AbstractDeconvolver


class Wiener(AbstractDeconvolver):
    """Wiener (Tikhonov-gradient) deconvolution: `deconvolve(..., method=Wiener(...))`.

    Attributes:
        lam: weight of `||grad l||^2` (data weight 1); `None` sets it from the frame's noise.
        iterations: preconditioned CG steps (static); 0 gives the plain closed form on the
            smoothly extended frame (docs/calibration.md#wiener-iterations).

    `WienerConfig` is the same class under its compatibility name.
    """

    name: ClassVar[str] = "wiener"
    lam: Float[Array, ""] | None = eqx.field(default=None, converter=as_optional_scalar)
    iterations: int = eqx.field(default=6, static=True)

    def resolve(self, noise: Callable[[], float]) -> "Wiener":
        """`lam` left `None` set from the frame's noise (`_noise.WIENER_LAM`)."""
        return _noise.with_lam(self, noise, _noise.WIENER_LAM)

    def solve(self, image: Float[Array, "h w"], kernel: Float[Array, "k k"]) -> Float[Array, "h w"]:
        return wiener(image, kernel, self)


WienerConfig = Wiener  # the compatibility name


def wiener_periodic(
    y: Float[Array, "H W"], otf: Complex[Array, "H W//2+1"], lam: Float[Array, ""]
) -> Float[Array, "H W"]:
    """Closed-form circular Wiener filter `conj(H) Y / (|H|^2 + lam |D|^2)`, `|D|^2` the
    gradient's power (equal to the 5-point Laplacian's transfer function)."""
    reg = lam * _fft.derivative_otf(y.shape)
    den = (jnp.abs(otf) ** 2 + reg).astype(otf.dtype)
    return jnp.fft.irfft2(jnp.conj(otf) * jnp.fft.rfft2(y) / den, s=y.shape)


def wiener(
    y: Float[Array, "h w"], kernel: Float[Array, "k k"], cfg: Wiener
) -> Float[Array, "h w"]:
    """Deconvolved frame of one channel, clipped to `[0, 1]`; `cfg.lam` resolved."""
    geom, otf, mask = _fft.problem(y, kernel)
    reg = cfg.lam * _fft.derivative_otf(geom.latent)
    inv_precond = 1.0 / (jnp.abs(otf) ** 2 + reg)

    def apply_a(xf):
        blurred = jnp.fft.irfft2(otf * xf, s=geom.latent)
        return jnp.conj(otf) * jnp.fft.rfft2(mask * blurred) + reg.astype(xf.dtype) * xf

    b = jnp.conj(otf) * jnp.fft.rfft2(_fft.embed(y, geom))
    x0 = jnp.fft.rfft2(wiener_periodic(_fft.periodic_fill(y, geom), otf, cfg.lam))
    weights = _linalg.rfft_weights(geom.latent)
    xf = _linalg.pcg_fourier(apply_a, b, x0, inv_precond, weights, cfg.iterations)
    x = jnp.fft.irfft2(xf, s=geom.latent)
    return jnp.clip(_fft.crop(x, geom), 0.0, 1.0)
