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

Beyond translation, `Rotation` (the camera turning about its optical centre, three angles
with the intrinsics) and `Affine` (a first-order image-plane field, six numbers) are linear
flows: the displacement of the content at `(x, y)` over the window is `basis(x, y) @ params`,
so the blur varies over the frame (`_field.py` turns them into a kernel per region).
Their parameters are px too (displacements at reference points, docs/algorithms.md#motion-models),
so the solver's px tolerances, start grid and curvature probes mean the same for every model.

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
    def name(self) -> str:
        """The model's name in reports and on the command line (`--motion`)."""
        return type(self).__name__.lower()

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


class LinearFlow(AbstractMotionModel):
    """A motion whose displacement over the window is linear in its parameters:
    `d(x, y) = basis(x, y) @ params` px, and `x' = x - s d(x, y)` (first order in the window's
    motion, like eq. 1). Subclasses give `basis`, `n_params` and `from_translation`."""

    @abc.abstractmethod
    def basis(self, x, y) -> tuple[tuple[Array, ...], tuple[Array, ...]]:
        """The `[2, P]` flow basis at positions `x, y` (any shape, px), as two rows of `P`
        arrays shaped like `x`: `d_x = sum_j rows[0][j] params[j]`, likewise `d_y`."""

    def flow(self, params, x, y):
        """Displacement `(d_x, d_y)` px over the window of the content at `x, y` (any shape)."""
        bx, by = self.basis(x, y)
        dx = sum(b * params[j] for j, b in enumerate(bx))
        dy = sum(b * params[j] for j, b in enumerate(by))
        return dx, dy

    def warp(self, params, x, y, s):
        dx, dy = self.flow(params, x, y)
        return x - s * dx, y - s * dy

    def start_grid(self, max_displacement, step):
        grid = translation_grid(max_displacement, step)
        return np.stack([np.asarray(self.from_translation(jnp.asarray(u))) for u in grid])

    def jacobian(self, point) -> Float[Array, "2 P"]:
        """`[2, P]` derivative of the displacement at `point` `(x, y)` px in the parameters."""
        bx, by = self.basis(point[0], point[1])
        return jnp.stack([jnp.stack([jnp.asarray(b, jnp.float32) for b in row]) for row in (bx, by)])

    def displacement(self, params, point):
        return self.jacobian(point) @ params

    def displacement_curvature(self, params, curvature, point):
        # The information the window's loss holds about the displacement at `point`: invert the
        # covariance `J H^-1 J'` of the displacement that the parameters' curvature `H` implies
        # (the Laplace approximation marginalised over the other directions). A small ridge
        # keeps a flat direction (no events along it) finite.
        j = self.jacobian(point)
        h = 0.5 * (curvature + curvature.T)
        ridge = 1e-6 * (jnp.trace(jnp.abs(h)) / h.shape[0] + 1e-12)
        cov = j @ jnp.linalg.solve(h + ridge * jnp.eye(h.shape[0], dtype=h.dtype), j.T)
        return jnp.linalg.inv(0.5 * (cov + cov.T))


class Rotation(LinearFlow):
    """The camera turning about its optical centre (a scene far away, or any scene while the
    camera only rotates): three small angles per window, as px.

    With `(xn, yn) = ((x - cx) / fx, (y - cy) / fy)` and the content's rotation `theta` (rad
    over the window, about the camera's x, y and z axes; `b' = b + theta x b` for a bearing
    `b = (xn, yn, 1)`), the content moves by `fx (theta_y (1 + xn^2) - theta_x xn yn -
    theta_z yn)` along x and `fy (-theta_x (1 + yn^2) + theta_y xn yn + theta_z xn)` along y.
    The parameters are `(fx theta_y, -fy theta_x, r theta_z)`: the displacement at the
    principal point (px) and the roll's displacement at `r = hypot(cx, cy)` px from it (about
    the frame's corner).

    Attributes:
        fx, fy: focal lengths, px.
        cx, cy: principal point, px (pixel centres at integers).
    """

    fx: float = eqx.field(static=True)
    fy: float = eqx.field(static=True)
    cx: float = eqx.field(static=True)
    cy: float = eqx.field(static=True)

    @property
    def n_params(self) -> int:
        return 3

    @property
    def radius(self) -> float:
        """`r`, px: the roll parameter's reference distance from the principal point."""
        return max(math.hypot(self.cx, self.cy), 1.0)

    def basis(self, x, y):
        xn, yn = (x - self.cx) / self.fx, (y - self.cy) / self.fy
        r = self.radius
        # Columns: p0 = fx theta_y, p1 = -fy theta_x, p2 = r theta_z.
        bx = (1.0 + xn * xn, (self.fx / self.fy) * xn * yn, -(self.fx / r) * yn)
        by = ((self.fy / self.fx) * xn * yn, 1.0 + yn * yn, (self.fy / r) * xn)
        return bx, by

    def from_translation(self, u):
        return jnp.stack([u[0], u[1], jnp.zeros((), jnp.asarray(u).dtype)])


class Affine(LinearFlow):
    """A first-order image-plane field (translation, rotation, scale and shear of the content;
    a plane's motion to first order, or a mild parallax): six numbers per window, px.

    `d_x = p0 + p2 xr + p3 yr`, `d_y = p1 + p4 xr + p5 yr` with `(xr, yr) = ((x - cx) / r,
    (y - cy) / r)` and `r = hypot(cx, cy)`: `p0, p1` are the displacement at `(cx, cy)` and
    `p2..p5` the field's change at `r` px from it (about the frame's corner).

    Attributes:
        cx, cy: the field's centre, px (the frame centre).
    """

    cx: float = eqx.field(static=True)
    cy: float = eqx.field(static=True)

    @property
    def n_params(self) -> int:
        return 6

    def basis(self, x, y):
        r = max(math.hypot(self.cx, self.cy), 1.0)
        xr, yr = (x - self.cx) / r, (y - self.cy) / r
        one, zero = 1.0 + 0.0 * xr, 0.0 * xr
        return (one, zero, xr, yr, zero, zero), (zero, one, zero, zero, xr, yr)

    def from_translation(self, u):
        z = jnp.zeros((), jnp.asarray(u).dtype)
        return jnp.stack([u[0], u[1], z, z, z, z])


def frame_centre(sensor_size: tuple[int, int]) -> Float[Array, "2"]:
    """`(x, y)` px of the centre of a `(width, height)` sensor (pixel centres at integers)."""
    width, height = sensor_size
    return jnp.array([0.5 * (width - 1), 0.5 * (height - 1)], jnp.float32)
