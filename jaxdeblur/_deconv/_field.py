"""Spatially varying deconvolution: a frame blurred by a kernel field.

Efficient filter flow (Hirsch et al., CVPR 2010) models a frame whose blur varies smoothly as
`sum_r K_r * (w_r x)`, with blending weights `w_r` that form a partition of unity
(`_field.hat_weights`). With Cho et al.'s method (the default), that model is the data term of
Cho's EM (`_cho.em_solve`) on the enlarged latent grid (unknown boundary, outliers, saturation):
`FieldBlur` applies it with one FFT pair per region patch (the support of its weight plus the
kernel's reach, all patches of one size, `vmap`ped), and its adjoint likewise. Every pixel is
then explained by the blend of its neighbouring kernels, so the restored frame has no seams
and no patch sees another region's blur.

Other methods have no field solver: each region's patch is deconvolved with its own kernel
and the restored patches are blended with the same weights (`blend_patches`).
"""

import typing

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Complex, Float

from .._errors import InputError
from .._field import KernelField, hat_weights, pad_kernels
from .._image import as_float_image
from . import _fft, apply_method, as_method, check_kernel, estimate_noise, pad_kernel
from ._cho import Cho, em_solve, support_radius
from ._method import AbstractDeconvolver


class FieldBlur(typing.NamedTuple):
    """The filter-flow blur `sum_r K_r * (w_r x)` on a latent grid (`_cho.em_solve`'s operator).

    Attributes:
        otfs: `[R, Ly, Lx//2+1]` each region's kernel on its patch grid (`R = gy gx` regions,
            row by row).
        weights: `[R, Ly, Lx]` each region's blending weight over its patch.
        rows: `[gy Ly]` the latent-grid rows of the patches of each row of regions, one row of
            regions after the other, offset by `pad` (patches may reach past the grid: those
            parts carry zero weight).
        cols: `[gx Lx]` the same for the columns of each column of regions.
        pad: px of zeros around the latent grid that the patches index into (static).
        h2: `[H, W//2+1]` the regions' mean `|H_r|^2` on the latent grid (preconditioner).
    """

    otfs: Complex[Array, "r ly lx2"]
    weights: Float[Array, "r ly lx"]
    rows: Array
    cols: Array
    pad: int
    h2: Float[Array, "H W2"]

    # A region's patch is the product of its row of regions' rows and its column of regions'
    # columns, so the patches are cut (and added back) one axis at a time: two gathers (and
    # scatters) of whole rows and columns instead of one of single pixels, a fraction of
    # the time on a CPU (docs/calibration.md#implementation-choices).

    def _gather(self, x):
        r, ly, lx = self.weights.shape
        gy, gx = self.rows.shape[0] // ly, self.cols.shape[0] // lx
        strips = jnp.pad(x, self.pad)[self.rows][:, self.cols]  # [gy Ly, gx Lx]
        return strips.reshape(gy, ly, gx, lx).transpose(0, 2, 1, 3).reshape(r, ly, lx)

    def _scatter(self, patches, shape):
        r, ly, lx = patches.shape
        gy, gx = self.rows.shape[0] // ly, self.cols.shape[0] // lx
        big_h, big_w = shape[0] + 2 * self.pad, shape[1] + 2 * self.pad
        # Along the columns first (the scattered axis leading, so each update is contiguous).
        by_col = patches.reshape(gy, gx, ly, lx).transpose(1, 3, 0, 2).reshape(gx * lx, gy, ly)
        strips = jnp.zeros((big_w, gy, ly), patches.dtype).at[self.cols].add(by_col)
        strips = strips.transpose(1, 2, 0).reshape(gy * ly, big_w)
        out = jnp.zeros((big_h, big_w), patches.dtype).at[self.rows].add(strips)
        return out[self.pad:self.pad + shape[0], self.pad:self.pad + shape[1]]

    def forward(self, p, pf):
        del pf  # the patches have their own grids
        ly, lx = self.weights.shape[1:]
        blurred = jnp.fft.irfft2(jnp.fft.rfft2(self._gather(p) * self.weights) * self.otfs, s=(ly, lx))
        return self._scatter(blurred, p.shape)

    def blur(self, x):
        return self.forward(x, None)

    def adjoint_spectrum(self, r):
        ly, lx = self.weights.shape[1:]
        back = jnp.fft.irfft2(jnp.fft.rfft2(self._gather(r)) * jnp.conj(self.otfs), s=(ly, lx))
        return jnp.fft.rfft2(self._scatter(back * self.weights, r.shape))

    def power(self):
        return self.h2


def field_geometry(frame_shape: tuple[int, int], field: KernelField, side: int):
    """Host side: the latent geometry for kernels of side `side`, and each region's patch on
    it: `(geom, (ly, lx), rows [gy ly], cols [gx lx], weights [R, ly, lx], pad)` (`FieldBlur`)."""
    geom = _fft.geometry(frame_shape, side)
    c, q = geom.offset, side // 2
    (big_h, big_w), (gx, gy) = geom.latent, field.grid
    axes = []
    for n_lat, n_frame, centres in ((big_h, frame_shape[0], field.centres[:, 0, 1]),
                                    (big_w, frame_shape[1], field.centres[0, :, 0])):
        # Weights on the latent grid in frame coordinates (constant beyond the outer centres),
        # and none past the frame's border band: the FFT grid's padding there blurs into no
        # frame pixel, so no region's patch needs to reach it.
        w = hat_weights(np.arange(n_lat) - c, centres)
        w[:, n_frame + 2 * c:] = 0.0
        supports = [np.nonzero(wi)[0] for wi in w]
        length = _fft.fft_size(max(s[-1] - s[0] + 1 for s in supports) + 2 * q + 1)
        starts = np.array([s[0] - q for s in supports])
        axes.append((w, length, starts))
    (wy, ly, y0), (wx, lx, x0) = axes
    pad = max(ly, lx)
    rows = np.concatenate([y0[j] + np.arange(ly) for j in range(gy)]) + pad
    cols = np.concatenate([x0[i] + np.arange(lx) for i in range(gx)]) + pad

    def window(w, start, length):
        padded = np.pad(w, pad)
        return padded[start + pad:start + pad + length]

    weights = np.stack([window(wy[j], y0[j], ly)[:, None] * window(wx[i], x0[i], lx)[None, :]
                        for j in range(gy) for i in range(gx)])
    return geom, (ly, lx), rows, cols, weights.astype(np.float32), pad


@eqx.filter_jit
@eqx.debug.assert_max_traces(max_traces=None)  # counts traces (tests guard retracing)
def cho_field(y: Float[Array, "h w"], kernels: Float[Array, "r k k"], weights, rows, cols,
              cfg: Cho, *, latent: tuple[int, int], patch: tuple[int, int], pad: int):
    """One channel deconvolved with Cho's EM under the filter-flow blur (see the module),
    clipped to `[0, 1]`; `cfg.lam`, `cfg.sigma` resolved."""
    geom = _fft.geometry(y.shape, kernels.shape[-1])
    otfs = jax.vmap(lambda k: _fft.psf_to_otf(k, patch))(kernels)
    h2 = jnp.mean(jax.vmap(lambda k: jnp.abs(_fft.psf_to_otf(k, latent)) ** 2)(kernels), axis=0)
    op = FieldBlur(otfs, weights, rows, cols, pad, h2)
    x = em_solve(y, geom, _fft.frame_mask(geom), op, cfg, support_radius(kernels))
    return jnp.clip(_fft.crop(x, geom), 0.0, 1.0)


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
        method: as `deconvolve` (`None` = `Cho()`: the filter-flow solve; other methods run
            patch by patch); settings left `None` are set from the frame's noise level (the
            wavelet estimate: one kernel's spectrum does not describe the whole frame).

    Returns:
        `[h, w(, c)]` float32 numpy array in `[0, 1]`.
    """
    method = as_method(method, where="deconvolve_field")
    img = as_float_image(image, "image")
    h, w = img.shape[:2]
    if tuple(field.sensor_size) != (w, h):
        raise InputError(f"deconvolve_field: the field is for a {field.sensor_size[0]}x"
                         f"{field.sensor_size[1]} frame, the image is {w}x{h}")
    ks = [check_kernel(k) for k in field.kernels.reshape(-1, *field.kernels.shape[2:])]
    side = max(k.shape[0] for k in ks)
    method = method.resolve(lambda: estimate_noise(img))
    if not isinstance(method, Cho):
        return blend_patches(img, field, pad_kernels(ks, side), method)
    kernels = pad_kernels(ks, side)
    geom, patch, rows, cols, weights, pad = field_geometry((h, w), field, kernels.shape[-1])
    args = (jnp.asarray(kernels), jnp.asarray(weights), jnp.asarray(rows), jnp.asarray(cols), method)
    static = dict(latent=geom.latent, patch=patch, pad=pad)
    if img.ndim == 2:
        return np.asarray(cho_field(jnp.asarray(img), *args, **static))
    return np.stack([np.asarray(cho_field(jnp.asarray(img[..., ch]), *args, **static))
                     for ch in range(img.shape[2])], axis=-1)


def blend_patches(img: np.ndarray, field: KernelField, kernels: np.ndarray,
                  method: AbstractDeconvolver) -> np.ndarray:
    """Each region's patch (its weight's support plus one kernel side) deconvolved with its
    own kernel by `method` (all in one `vmap`), blended with the weights."""
    h, w = img.shape[:2]
    gx, gy = field.grid
    side = kernels.shape[-1]
    lx, x0 = patch_layout(w, field.centres[0, :, 0], side)
    ly, y0 = patch_layout(h, field.centres[:, 0, 1], side)
    kernels = np.stack([pad_kernel(k, (ly, lx)) for k in kernels])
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
