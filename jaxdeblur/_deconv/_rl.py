"""Richardson-Lucy deconvolution with an unknown boundary (Bertero and Boccacci, 2005).

The multiplicative update of the Poisson likelihood restricted to the frame:
`l <- l / (k^T M 1) * k^T (M b / (k * l))`, on the enlarged latent grid (`_fft.py`). The
normaliser `k^T M 1` is 1 deep inside the frame and falls off in the band outside it, which is
what lets the band's unknowns absorb the blur that crosses the frame's edge; grid pixels that no
frame pixel sees keep their starting value.
"""

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import _fft
from ._method import AbstractDeconvolver


class RichardsonLucy(AbstractDeconvolver):
    """Richardson-Lucy deconvolution: `deconvolve(..., method=RichardsonLucy(...))`.

    Attributes:
        iterations: multiplicative updates (static); the iteration count is the regulariser.

    `RichardsonLucyConfig` is the same class under its compatibility name.
    """

    name: ClassVar[str] = "rl"
    iterations: int = eqx.field(default=30, static=True)

    def solve(self, image: Float[Array, "h w"], kernel: Float[Array, "k k"]) -> Float[Array, "h w"]:
        return richardson_lucy(image, kernel, self)


RichardsonLucyConfig = RichardsonLucy  # the compatibility name


def richardson_lucy(
    y: Float[Array, "h w"], kernel: Float[Array, "k k"], cfg: RichardsonLucy
) -> Float[Array, "h w"]:
    """Deconvolved frame of one channel, clipped to `[0, 1]`."""
    geom, otf, mask = _fft.problem(y, kernel)
    y_lat = _fft.embed(jnp.maximum(y, 0.0), geom)
    eps = 1e-6
    norm = _fft.blur_adjoint(mask, otf)
    seen = norm > 1e-3
    inv_norm = jnp.where(seen, 1.0 / jnp.where(seen, norm, 1.0), 0.0)
    x0 = jnp.maximum(_fft.periodic_fill(y, geom), eps)

    def step(_, x):
        ratio = mask * y_lat / jnp.maximum(_fft.blur(x, otf), eps)
        update = _fft.blur_adjoint(ratio, otf) * inv_norm
        return jnp.where(seen, jnp.maximum(x * update, 0.0), x)

    x = jax.lax.fori_loop(0, cfg.iterations, step, x0)
    return jnp.clip(_fft.crop(x, geom), 0.0, 1.0)
