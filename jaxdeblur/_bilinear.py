"""Bilinear corners and weights, shared by the IWE's voting (`_contrast`) and the kernel's
splat (`_kernel`), for numpy (host) and jax.numpy (traced) arrays alike.

Corner order everywhere: `(x0, y0), (x0 + 1, y0), (x0, y0 + 1), (x0 + 1, y0 + 1)`, x = column,
y = row, px.
"""

import jax.numpy as jnp
import numpy as np

CORNER_OFFSETS = ((0, 0), (1, 0), (0, 1), (1, 1))  # (dx, dy) of each corner, px


def floor_split(x, y, xp=jnp):
    """`(i, j, fx, fy)`: integer top-left corner (column `i`, row `j`) of positions `x, y` px
    and their fractional parts in `[0, 1)`; `xp` is `numpy` (int64 corners) or `jax.numpy`
    (int32)."""
    x0 = xp.floor(x)
    y0 = xp.floor(y)
    fx = x - x0
    fy = y - y0
    index = np.int64 if xp is np else jnp.int32
    return x0.astype(index), y0.astype(index), fx, fy


def bilinear_weights(fx, fy):
    """The four corner weights of fractional parts `fx, fy`, in `CORNER_OFFSETS` order."""
    return ((1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy)


def splat_corners(points, mass, size: int, xp=jnp):
    """Bilinear splat of `points` `[P, 2]` (dx, dy) px onto a `size x size` grid centred at
    `size // 2`: for each corner, `(flat index [P], on-grid mask [P], mass * weight [P])`."""
    c = size // 2
    i, j, fx, fy = floor_split(points[:, 0] + c, points[:, 1] + c, xp)
    out = []
    for (dx, dy), wgt in zip(CORNER_OFFSETS, bilinear_weights(fx, fy)):
        rr, cc = j + dy, i + dx
        ok = (rr >= 0) & (rr < size) & (cc >= 0) & (cc < size)
        out.append((rr * size + cc, ok, mass * wgt))
    return out
