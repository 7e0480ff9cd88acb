"""Rasterise a displacement trajectory into a blur kernel (PSF).

CONTRACT conventions: `K` is 2-D float32, odd size, non-negative, sums to 1, `K[row, col]`;
it is the time density of the content displacement `d(t)` over the exposure, and displacement
`(dx, dy)` px lands at `K[k//2 + dy, k//2 + dx]`, so `K[k//2, k//2]` is zero displacement and
`blurred = scipy.signal.convolve2d(sharp_mid, K, mode="same")`.

Host-side numpy: the kernel's size depends on the trajectory's extent, a data-dependent shape.
"""

import numpy as np

from ._custom_types import Float
from ._errors import InputError

MAX_STEP = 0.25  # px between splatted points (ALGORITHMS.md section 3)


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

    c = size // 2
    col = pts[:, 0] + c
    row = pts[:, 1] + c
    c0 = np.floor(col)
    r0 = np.floor(row)
    fc = col - c0
    fr = row - r0
    c0 = c0.astype(np.int64)
    r0 = r0.astype(np.int64)
    k = np.zeros(size * size, np.float64)
    for dr, dc, wgt in (
        (0, 0, (1 - fr) * (1 - fc)),
        (0, 1, (1 - fr) * fc),
        (1, 0, fr * (1 - fc)),
        (1, 1, fr * fc),
    ):
        rr, cc = r0 + dr, c0 + dc
        ok = (rr >= 0) & (rr < size) & (cc >= 0) & (cc < size)
        k += np.bincount(rr[ok] * size + cc[ok], (mass * wgt)[ok], minlength=size * size)
    k = k.reshape(size, size)
    total = k.sum()
    if total <= 0:
        raise InputError(f"the trajectory lies entirely outside a {size}x{size} kernel")
    return (k / total).astype(np.float32)
