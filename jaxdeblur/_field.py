"""Kernel fields: a blur kernel per region of the frame, for blur that varies over it.

A field holds `[gy, gx]` kernels at region centres laid on a regular grid (cell centres of a
`gx` by `gy` tiling of the frame). The kernel at any pixel is the bilinear blend of the four
nearest centres' kernels (constant beyond the outer centres): the weights `hat_weights` form a
partition of unity, and the same weights blend the patch-wise deconvolution
(`_deconv/_field.py`), so the restored frame has no seams.
"""

import dataclasses

import numpy as np

from ._errors import InputError


def region_centres(sensor_size: tuple[int, int], grid: tuple[int, int]) -> np.ndarray:
    """`[gy, gx, 2]` `(x, y)` px: the centres of a `gx` by `gy` tiling of a `(width, height)`
    frame (pixel centres at integers)."""
    (w, h), (gx, gy) = sensor_size, grid
    xs = (np.arange(gx) + 0.5) * w / gx - 0.5
    ys = (np.arange(gy) + 0.5) * h / gy - 0.5
    cx, cy = np.meshgrid(xs, ys)
    return np.stack([cx, cy], axis=-1)


def hat_weights(positions: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """`[g, n]` weights of `g` sorted `centres` at `n` `positions` along an axis (px):
    piecewise linear between neighbouring centres, 1 beyond the outer ones; they sum to 1
    everywhere."""
    return np.stack([np.interp(positions, centres, e) for e in np.eye(len(centres))])


@dataclasses.dataclass(frozen=True)
class KernelField:
    """Kernels on a grid of regions (host-side numpy arrays).

    Attributes:
        kernels: `[gy, gx, k, k]` float32 PSFs (docs/contract.md convention), each summing to 1.
        centres: `[gy, gx, 2]` `(x, y)` px of the regions' centres.
        sensor_size: `(width, height)` px of the frame.
        model: the motion model they were rasterised from (`"rotation"`, `"affine"`, or
            `"true"` for a simulator's ground truth).
        paths: `[gy, gx, M, 2]` px, each region centre's displacement at `M` common times
            over the exposure (the kernels are rasterised from them), or None.
    """

    kernels: np.ndarray
    centres: np.ndarray
    sensor_size: tuple[int, int]
    model: str = "rotation"
    paths: np.ndarray | None = None

    def __post_init__(self):
        k, c = np.asarray(self.kernels), np.asarray(self.centres)
        if k.ndim != 4 or k.shape[2] != k.shape[3] or k.shape[2] % 2 == 0:
            raise InputError(f"kernel field: kernels must be [gy, gx, k, k] with odd k, got {k.shape}")
        if c.shape != k.shape[:2] + (2,):
            raise InputError(f"kernel field: centres must be {k.shape[:2] + (2,)}, got {c.shape}")

    @property
    def grid(self) -> tuple[int, int]:
        """`(gx, gy)` regions across and down."""
        return int(self.kernels.shape[1]), int(self.kernels.shape[0])

    def weights(self) -> tuple[np.ndarray, np.ndarray]:
        """`([gx, w], [gy, h])` the blending weights along x and along y (`hat_weights`)."""
        w, h = self.sensor_size
        return (hat_weights(np.arange(w), self.centres[0, :, 0]),
                hat_weights(np.arange(h), self.centres[:, 0, 1]))

    def spread(self) -> float:
        """How differently the regions blur: the largest rms distance, px, between a region's
        path and the centre region's (0 for a uniform blur; needs `paths`)."""
        if self.paths is None:
            raise ValueError("this kernel field holds no paths")
        gx, gy = self.grid
        centre = self.paths[gy // 2, gx // 2]
        return float(np.sqrt(np.mean(np.sum((self.paths - centre) ** 2, axis=-1), axis=-1)).max())

    def save(self, path) -> None:
        """Write the field as `.npz` (`kernels`, `centres`, `sensor_size`, `model`)."""
        np.savez(path, kernels=self.kernels, centres=self.centres,
                 sensor_size=np.asarray(self.sensor_size), model=np.asarray(self.model))

    @classmethod
    def load(cls, path) -> "KernelField":
        """Read a field written by `save`; `InputError` naming the file if it is not one."""
        try:
            with np.load(path, allow_pickle=False) as z:
                return cls(kernels=z["kernels"].astype(np.float32), centres=z["centres"],
                           sensor_size=tuple(int(v) for v in z["sensor_size"]),
                           model=str(z["model"]))
        except InputError as e:
            raise InputError(f"{path}: {e}") from None
        except Exception as e:
            raise InputError(f"{path}: not a kernel field .npz ({type(e).__name__}: {e})") from None


def _interp_axis(values: np.ndarray, old: np.ndarray, new: np.ndarray, axis: int) -> np.ndarray:
    """Linear interpolation of `values` along `axis` from positions `old` to `new`, extended
    linearly beyond the outer positions."""
    if len(old) == 1:
        return np.repeat(values, len(new), axis=axis)
    i = np.clip(np.searchsorted(old, new) - 1, 0, len(old) - 2)
    t = (new - old[i]) / (old[i + 1] - old[i])
    a, b = np.take(values, i, axis=axis), np.take(values, i + 1, axis=axis)
    shape = [1] * values.ndim
    shape[axis] = len(new)
    t = t.reshape(shape)
    return (1 - t) * a + t * b


def refine_paths(centres: np.ndarray, paths: np.ndarray, sensor_size: tuple[int, int],
                 max_shift: float, max_regions: int) -> tuple[np.ndarray, np.ndarray]:
    """A finer grid for a field whose neighbouring paths differ by more than `max_shift` px rms:
    each axis along which they do is doubled (paths interpolated linearly between the old
    centres: a camera's motion field is smooth, while a blend of two different kernels is
    not the kernel between them) until they do not, the grid would exceed `max_regions`, or
    a cell would be narrower than the paths' reach (a region much smaller than its kernel is
    no longer local, and its patch costs the kernel's area however small the cell).
    `centres` `[gy, gx, 2]`, `paths` `[gy, gx, M, 2]`; returns the new pair."""

    def rms(a, b):
        return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=-1), axis=-1)).max()) if a.size else 0.0

    (w, h) = sensor_size
    reach = float(np.max(np.abs(paths))) + 0.5
    while True:
        gy, gx = paths.shape[:2]
        fx = 2 if rms(paths[:, 1:], paths[:, :-1]) > max_shift and w / (2 * gx) >= reach else 1
        fy = 2 if rms(paths[1:], paths[:-1]) > max_shift and h / (2 * gy) >= reach else 1
        if (fx, fy) == (1, 1) or gx * fx * gy * fy > max_regions:
            return centres, paths
        new = region_centres(sensor_size, (gx * fx, gy * fy))
        paths = _interp_axis(paths, centres[0, :, 0], new[0, :, 0], axis=1)
        paths = _interp_axis(paths, centres[:, 0, 1], new[:, 0, 1], axis=0)
        centres = new


def pad_kernels(kernels, size: int | None = None) -> np.ndarray:
    """`[..., s, s]` float32: square odd kernels zero-padded (centred) to a common side `s`
    (the largest, or `size`)."""
    ks = [np.asarray(k, np.float32) for k in kernels]
    side = size or max(k.shape[0] for k in ks)
    out = []
    for k in ks:
        r = (side - k.shape[0]) // 2
        out.append(np.pad(k, r))
    return np.stack(out)


def blur_field(sharp: np.ndarray, field: KernelField) -> np.ndarray:
    """The field's forward model: `sum_r K_r * (w_r sharp)` (efficient filter flow: each
    region's kernel applied to the sharp frame weighted by its blending weight; `[h, w]`)."""
    from scipy.signal import fftconvolve

    wx, wy = field.weights()
    out = np.zeros(sharp.shape, np.float64)
    gx, gy = field.grid
    for j in range(gy):
        for i in range(gx):
            weight = wy[j][:, None] * wx[i][None, :]
            out += fftconvolve(sharp * weight, field.kernels[j, i], mode="same")
    return out
