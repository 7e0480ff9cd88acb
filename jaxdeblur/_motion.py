"""Motion models of one window: how its `P` parameters warp the events, and what the kernel
stage takes from them.

The per-window solver (`_solve.estimate_windows`) maximises the contrast of the events warped
by `model.warp(params, x, y, s)` over `params` `[P]`; it starts from
`model.from_translation` of the half-window correlation (`init="correlation"`) or from the best
of `model.start_grid` (`init="grid"`), and hands the kernel stage `model.displacement` (the
image-plane displacement over the window at one point, px) and `model.displacement_curvature`
(the loss's curvature in that displacement). `Translation` (the paper's eq. 1, `P = 2`) is the
default; a rotation or affine model is a new subclass, with no change to the solver, the
batching or the report. A model is a static field of `KernelConfig` (it sets shapes), so it
must be hashable: give it static fields only.

Conventions: `x, y` event positions px, `s = (t - t_ref) / T` normalised time in the window
(`[-1/2, 1/2]`), `params = 0` is no motion.
"""

import abc
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, Float


class AbstractMotionModel(eqx.Module):
    """The motion of the content over one window, as `n_params` numbers (see the module)."""

    @property
    @abc.abstractmethod
    def n_params(self) -> int:
        """`P`, parameters per window."""

    @abc.abstractmethod
    def warp(
        self, params: Float[Array, " P"], x: Float[Array, " n"], y: Float[Array, " n"],
        s: Float[Array, " n"],
    ) -> tuple[Float[Array, " n"], Float[Array, " n"]]:
        """`[n]` positions px of the events moved back to the window centre (`s = 0`)."""

    @abc.abstractmethod
    def from_translation(self, u: Float[Array, "2"]) -> Float[Array, " P"]:
        """Parameters of the start from a translation `u` `[2]` px over the window (the
        half-window correlation's estimate)."""

    @abc.abstractmethod
    def start_grid(self, max_displacement: float, step: float) -> Float[np.ndarray, "G P"]:
        """Candidate parameters of `init="grid"` covering up to `max_displacement` px of
        motion per axis in steps of `step` px (float32 numpy)."""

    @abc.abstractmethod
    def displacement(self, params: Float[Array, " P"], point: Float[Array, "2"]) -> Float[Array, "2"]:
        """Image-plane displacement `[2]` px over the window of the content at `point` `(x, y)`
        px (the kernel stage uses the frame centre)."""

    @abc.abstractmethod
    def displacement_curvature(
        self, params: Float[Array, " P"], curvature: Float[Array, "P P"], point: Float[Array, "2"]
    ) -> Float[Array, "2 2"]:
        """The loss's `[P, P]` curvature in the parameters turned into its `[2, 2]` curvature
        in `displacement(params, point)`, per px^2 (the refit's weight)."""


def translation_grid(max_displacement: float, step: float) -> Float[np.ndarray, "G 2"]:
    """`[G, 2]` float32 displacements px on a square grid of spacing `step` covering
    `[-max_displacement, max_displacement]` per axis (x varies fastest)."""
    g = int(math.ceil(max_displacement / step))
    offs = step * np.arange(-g, g + 1, dtype=np.float32)
    gx, gy = np.meshgrid(offs, offs, indexing="xy")
    return np.stack([gx.ravel(), gy.ravel()], axis=-1)


class Translation(AbstractMotionModel):
    """A 2-D translation per window: `params = u`, the displacement of the content over the
    window, px; `x' = x - s u` (the paper's eq. 1 with `u = v T`)."""

    @property
    def n_params(self) -> int:
        return 2

    def warp(self, params, x, y, s):
        return x - s * params[0], y - s * params[1]

    def from_translation(self, u):
        return u

    def start_grid(self, max_displacement, step):
        return translation_grid(max_displacement, step)

    def displacement(self, params, point):
        return params

    def displacement_curvature(self, params, curvature, point):
        return curvature


def frame_centre(sensor_size: tuple[int, int]) -> Float[Array, "2"]:
    """`(x, y)` px of the centre of a `(width, height)` sensor (pixel centres at integers)."""
    width, height = sensor_size
    return jnp.array([0.5 * (width - 1), 0.5 * (height - 1)], jnp.float32)
