"""Rasterise a displacement trajectory into a blur kernel (PSF).

Kernel convention (docs/contract.md#1-conventions): `K` is 2-D float32, odd size, non-negative, sums to 1, `K[row, col]`;
it is the time density of the content displacement `d(t)` over the exposure, and displacement
`(dx, dy)` px lands at `K[k//2 + dy, k//2 + dx]`, so `K[k//2, k//2]` is zero displacement and
`blurred = scipy.signal.convolve2d(sharp_mid, K, mode="same")`.

`rasterise_kernel` is host-side numpy: the kernel's size (and the number of splatted points)
depends on the trajectory's extent, a data-dependent shape. `kernel_from_displacements` is the
pure JAX route from the jitted core's per-window displacements to a kernel of a fixed (static)
size: it works under `jax.jit`, `jax.vmap` and `jax.grad`.
"""

import jax.numpy as jnp
import numpy as np

from ._bilinear import splat_corners
from ._custom_types import Array, ArrayLike, Float
from ._errors import InputError
from ._trajectory import dense_trajectory, point_velocities

MAX_STEP = 0.25  # px between splatted points (docs/calibration.md#max_step)


def kernel_size_for(displacements: np.ndarray) -> int:
    """Smallest odd size holding every displacement with its bilinear footprint."""
    d = np.asarray(displacements, np.float64)
    half = int(np.ceil(np.max(np.abs(d)))) + 1 if d.size else 1
    return 2 * half + 1


def rasterise_kernel(
    displacements: Float[np.ndarray, "m 2"], *, size: int | None = None
) -> Float[np.ndarray, "k k"]:
    """The PSF of a trajectory sampled at equal time steps.

    Each of the `M - 1` segments between consecutive samples covers the same time, so it gets
    the same mass, spread evenly along it (the segment is cut into pieces of at most 0.25 px,
    each splatted at its midpoint with bilinear weights). One sample gives a (sub-pixel) delta.

    Arguments:
        displacements: `[M, 2]` content displacement `(dx, dy)` px at equal time steps,
            relative to mid-exposure.
        size: odd kernel size; `None` picks the smallest that holds the trajectory. Mass that
            falls outside a given size is dropped and the rest renormalised.

    Returns:
        `[size, size]` float32 kernel, non-negative, summing to 1.
    """
    d = np.asarray(displacements, np.float64)
    if d.ndim != 2 or d.shape[1] != 2 or d.shape[0] < 1:
        raise InputError(f"displacements must have shape [M, 2] with M >= 1, got {d.shape}")
    if not np.all(np.isfinite(d)):
        raise InputError("displacements contain NaN or inf")
    if size is None:
        size = kernel_size_for(d)
    size = int(size)
    if size < 1 or size % 2 == 0:
        raise InputError(f"kernel size must be odd and positive, got {size}")

    if d.shape[0] == 1:
        pts, mass = d, np.ones(1)
    else:
        seg = np.diff(d, axis=0)  # [M-1, 2]
        pieces = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / MAX_STEP)).astype(np.int64)
        owner = np.repeat(np.arange(seg.shape[0]), pieces)
        # Position of each piece's midpoint along its segment, in (0, 1).
        first = np.cumsum(pieces) - pieces
        frac = (np.arange(owner.size) - first[owner] + 0.5) / pieces[owner]
        pts = d[owner] + frac[:, None] * seg[owner]
        mass = 1.0 / (seg.shape[0] * pieces[owner])

    k = np.zeros(size * size, np.float64)
    for idx, ok, m in splat_corners(pts, mass, size, np):
        k += np.bincount(idx[ok], m[ok], minlength=size * size)
    k = k.reshape(size, size)
    total = k.sum()
    if total <= 0:
        raise InputError(f"the trajectory lies entirely outside a {size}x{size} kernel")
    return (k / total).astype(np.float32)


def splat_kernel(
    displacements: Float[ArrayLike, "m 2"], *, size: int
) -> Float[Array, "size size"]:
    """The PSF of a densely sampled trajectory, in JAX: equal mass per time step.

    Each of the `M - 1` steps between consecutive samples gets mass `1 / (M - 1)`, splatted at
    the step's midpoint with bilinear weights; mass outside the kernel is dropped and the rest
    renormalised (a trajectory entirely outside gives NaN). When no step is longer than
    0.25 px this is what `rasterise_kernel` computes (it cuts longer steps into pieces).

    Arguments:
        displacements: `[M, 2]`, `M >= 2`, content displacement `(dx, dy)` px at equal time
            steps, relative to mid-exposure.
        size: odd kernel size (static).

    Returns:
        `[size, size]` kernel in the input's float dtype, summing to 1, `K[size//2, size//2]`
        zero displacement.
    """
    size = int(size)
    if size < 1 or size % 2 == 0:
        raise ValueError(f"kernel size must be odd and positive, got {size}")
    d = jnp.asarray(displacements)
    if d.ndim != 2 or d.shape[1] != 2 or d.shape[0] < 2:
        raise ValueError(f"displacements must have shape [M, 2] with M >= 2, got {d.shape}")
    pts = 0.5 * (d[1:] + d[:-1])
    mass = 1.0 / (d.shape[0] - 1)
    k = jnp.zeros(size * size, d.dtype)
    for idx, ok, m in splat_corners(pts, mass, size, jnp):
        k = k.at[jnp.where(ok, idx, 0)].add(jnp.where(ok, m, 0.0))
    k = k.reshape(size, size)
    return k / jnp.sum(k)


def kernel_from_displacements(
    displacements: Float[ArrayLike, "n 2"],
    spacing: Float[ArrayLike, ""],
    length: Float[ArrayLike, ""],
    *,
    size: int,
    samples_per_interval: int | None = None,
    midpoint_correction: bool = True,
    taper: str = "hann",
    cos_turn: Float[ArrayLike, "2"] = (1.0, 1.0),
) -> Float[Array, "size size"]:
    """The blur kernel of per-window displacements, pure JAX (jit, vmap, grad; static shapes).

    The route of `estimate_kernel` after the solve (docs/algorithms.md), without its host-side
    refit: velocities `v_i = u_i / T`; with `midpoint_correction` the velocity at each window
    centre (`_trajectory.point_velocities`, for the estimator's `taper`); the quadratic fit and
    its integral (eq. 5) as a dense position curve of `samples_per_interval` equal time steps
    per interval, zero at mid-exposure (`_trajectory.dense_trajectory`); and equal mass per
    time step splatted bilinearly (`splat_kernel`) onto a `size x size` kernel. It equals
    `rasterise_kernel(dense_trajectory(...)[1], size=size)` to float32 rounding when no time
    step is longer than 0.25 px (`_trajectory.samples_for` picks such a step count on the
    host).

    Arguments:
        displacements: `[N, 2]` px, each window's displacement (`estimate_windows(...)`
            `.displacement`).
        spacing: `D`, the window spacing, s (`WindowInfo.spacing`).
        length: `T`, the window length, s (`WindowInfo.length`).
        size: odd kernel size (static); mass outside it is dropped and the rest renormalised.
        samples_per_interval: time steps per interval (static); `None` takes `4 * size`, steps
            of at most about a quarter of a pixel for a path that stays inside the kernel and
            moves at most `size` px per interval.
        midpoint_correction: apply the window-centre correction (`KernelConfig`'s default).
        taper: the estimate's event time weighting, `KernelConfig.taper` (static).
        cos_turn: `[2]` turn cosines of the correction's end extension (1 = cubic).

    Returns:
        `[size, size]` kernel, non-negative, summing to 1, `K[size//2, size//2]` at zero
        displacement (docs/contract.md conventions).
    """
    u = jnp.asarray(displacements)
    if not jnp.issubdtype(u.dtype, jnp.floating):
        u = u.astype(jnp.float32)
    spacing = jnp.asarray(spacing, u.dtype)
    length = jnp.asarray(length, u.dtype)
    S = 4 * int(size) if samples_per_interval is None else int(samples_per_interval)
    v = u / length
    if midpoint_correction:
        v = point_velocities(v, length / spacing, taper=taper, cos_turn=cos_turn)
    _, pos = dense_trajectory(v, spacing, samples_per_interval=S)
    return splat_kernel(pos, size=size)
