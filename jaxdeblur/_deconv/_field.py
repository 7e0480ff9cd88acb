"""Spatially varying deconvolution: a kernel field restored patch by patch.

Efficient filter flow (Hirsch et al., CVPR 2010) models a frame whose blur varies smoothly as
`sum_r K_r * (w_r x)`, with blending weights `w_r` that form a partition of unity
(`_field.hat_weights`). Its inverse here is patch-wise: each region's patch (the support of its
weight plus a margin of one kernel side) is deconvolved with the region's kernel by the method
(Cho et al. by default, with its unknown boundary, so a patch edge is handled like the frame's),
all patches in one program (`vmap` over patches of one size, per-patch FFTs); the restored
patches are then blended with the same weights. Inside a region's support the blur differs
from the region's kernel by at most the change to the neighbouring centres, and the blend
follows the kernels' own interpolation, so there are no seams.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import InputError
from .._field import KernelField, pad_kernels
from .._image import as_float_image
from . import apply_method, as_method, check_kernel, estimate_noise, pad_kernel
from ._method import AbstractDeconvolver


def patch_layout(n: int, centres: np.ndarray, margin: int) -> tuple[int, np.ndarray]:
    """Along one axis of `n` px with region `centres` `[g]`: the common patch length and each
    patch's first px `[g]`, so that patch `i` holds the support of region `i`'s blending
    weight (up to the neighbouring centres) plus `margin` px each side, inside the frame."""
    g = len(centres)
    if g == 1:
        return n, np.zeros(1, np.int64)
    spacing = float(np.max(np.diff(centres)))
    length = min(n, int(np.ceil(2 * spacing)) + 2 * margin + 1)
    lo = np.floor(np.concatenate([[0.0], centres[:-1]]) - margin).astype(np.int64)
    return length, np.clip(lo, 0, n - length)


@eqx.filter_jit
@eqx.debug.assert_max_traces(max_traces=None)  # counts traces (tests guard retracing)
def solve_patches(patches, kernels, method: AbstractDeconvolver):
    """`[R, ph, pw(, c)]` patches deconvolved with their `[R, k, k]` kernels, one method."""
    return jax.vmap(lambda im, k: apply_method(method, im, k))(patches, kernels)


def deconvolve_field(
    image, field: KernelField, *, method: AbstractDeconvolver | str | None = None,
) -> np.ndarray:
    """Non-blind deconvolution of a frame whose blur varies over it (see the module).

    Arguments:
        image: `[h, w]` or `[h, w, c]` float in `[0, 1]` (uint8/uint16 scaled), the blurred
            frame; `(w, h)` must be the field's `sensor_size`.
        field: the kernel of each region (`KernelField`).
        method: as `deconvolve` (`None` = `Cho()`); settings left `None` are set from the
            frame's noise level with the field's centre kernel, once for every patch.

    Returns:
        `[h, w(, c)]` float32 numpy array in `[0, 1]`.
    """
    method = as_method(method, where="deconvolve_field")
    img = as_float_image(image, "image")
    h, w = img.shape[:2]
    if tuple(field.sensor_size) != (w, h):
        raise InputError(f"deconvolve_field: the field is for a {field.sensor_size[0]}x"
                         f"{field.sensor_size[1]} frame, the image is {w}x{h}")
    gx, gy = field.grid
    ks = [check_kernel(k) for k in field.kernels.reshape(-1, *field.kernels.shape[2:])]
    side = max(k.shape[0] for k in ks)
    lx, x0 = patch_layout(w, field.centres[0, :, 0], side)
    ly, y0 = patch_layout(h, field.centres[:, 0, 1], side)
    kernels = np.stack([pad_kernel(k, (ly, lx)) for k in pad_kernels(ks, side)])
    centre = kernels[(gy // 2) * gx + gx // 2]
    method = method.resolve(lambda: estimate_noise(img, centre))
    patches = np.stack([img[y0[j]:y0[j] + ly, x0[i]:x0[i] + lx]
                        for j in range(gy) for i in range(gx)])
    restored = np.asarray(solve_patches(jnp.asarray(patches), jnp.asarray(kernels), method))
    wx, wy = field.weights()
    out = np.zeros(img.shape, np.float64)
    for j in range(gy):
        for i in range(gx):
            weight = wy[j, y0[j]:y0[j] + ly, None] * wx[i, None, x0[i]:x0[i] + lx]
            if img.ndim == 3:
                weight = weight[..., None]
            out[y0[j]:y0[j] + ly, x0[i]:x0[i] + lx] += weight * restored[j * gx + i]
    return np.clip(out, 0.0, 1.0).astype(np.float32)
