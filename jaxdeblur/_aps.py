"""APS frame noise: a DAVIS-like model for the simulators, and column offsets read off frames.

An active-pixel (APS) frame carries, besides the scene: shot noise (Poisson in the collected
electrons), read noise, a fixed pattern per pixel (offset and gain) and per column (the column
amplifiers' offsets), and the ADC's quantisation. The column offsets are the part that
deconvolution hurts most: they are constant down each column, so a blur kernel with any
horizontal extent turns them into stripes (docs/algorithms.md#aps-frame-noise).
`estimate_column_offsets` reads them off a frame (or several frames of one sensor), and
`remove_column_offsets` subtracts them before deconvolution.
"""

import dataclasses

import numpy as np

from ._errors import InputError

@dataclasses.dataclass(frozen=True)
class ApsNoise:
    """A DAVIS-like APS noise model, intensities in `[0, 1]` (1 = full scale).

    The default values are assumptions of the right order for a DAVIS346's APS (total noise
    near 1 % of full scale at mid grey, visible column noise, 8-bit output), not a calibration
    of any one sensor.

    Attributes:
        full_well: electrons at full scale; shot noise std `sqrt(I / full_well)`.
        read: read noise std.
        pixel_offset: per-pixel offset std (dark signal non-uniformity), fixed per sensor.
        pixel_gain: per-pixel relative gain std (photo-response non-uniformity), fixed.
        column_offset: per-column offset std, fixed.
        bits: ADC bits (quantisation to `2^bits - 1` levels); 0 = none.
    """

    full_well: float = 10000.0
    read: float = 0.004
    pixel_offset: float = 0.003
    pixel_gain: float = 0.01
    column_offset: float = 0.005
    bits: int = 8

    def __post_init__(self):
        values = (self.full_well, self.read, self.pixel_offset, self.pixel_gain, self.column_offset)
        if not (self.full_well > 0 and all(np.isfinite(v) and v >= 0 for v in values)
                and int(self.bits) == self.bits and 0 <= self.bits <= 16):
            raise InputError(f"ApsNoise: full_well > 0, stds >= 0 and bits in 0..16, got {self}")

    def fixed_pattern(self, shape: tuple[int, int], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """`(gain [h, w], offset [h, w])`: one sensor's fixed pattern (per-pixel gain and
        offset, plus the per-column offset in `offset`)."""
        h, w = shape
        gain = 1.0 + self.pixel_gain * rng.standard_normal((h, w))
        offset = self.pixel_offset * rng.standard_normal((h, w)) + self.column_offset * rng.standard_normal(w)
        return gain, offset

    def apply(self, frame: np.ndarray, pattern: tuple[np.ndarray, np.ndarray],
              rng: np.random.Generator) -> np.ndarray:
        """`frame` (`[h, w]` or `[h, w, c]`, `[0, 1]`) as the sensor records it, with the fixed
        `pattern` of `fixed_pattern` and fresh shot and read noise from `rng`; clipped to
        `[0, 1]` and quantised."""
        gain, offset = pattern
        if frame.ndim == 3:
            gain, offset = gain[..., None], offset[..., None]
        electrons = rng.poisson(np.clip(frame * gain, 0.0, None) * self.full_well)
        out = electrons / self.full_well + offset + self.read * rng.standard_normal(frame.shape)
        out = np.clip(out, 0.0, 1.0)
        if self.bits:
            levels = 2 ** int(self.bits) - 1
            out = np.round(out * levels) / levels
        return out


def estimate_column_offsets(frames) -> np.ndarray:
    """`[w]` the per-column offsets of one sensor, zero-median, read off one grey frame
    `[h, w]` or several `[n, h, w]` (for colour frames pass their luminance).

    A column's offset `c_j` shows in every row's second difference across the columns,
    `d = y_j - (y_{j-1} + y_{j+1}) / 2 = (L c)_j + (the scene's)`, and the scene's part is small
    on a blurred frame and changes sign along a column. So `m_j`, the median of `d` down the
    column (and over the frames), is `(L c)_j` plus noise, and `c` is its Wiener inverse, each
    median weighted by its noise (from the spread of `d` down its column, large where the scene
    makes `d` vary) against the offsets' variance (what `m` varies by beyond that noise). Offsets of
    one column only are the best determined, slow changes across many columns the least (they
    look like the scene's shading, and deconvolution leaves them alone). A scene edge that runs
    the height of the frame leaks in; frames of a moving camera, where it moves between frames,
    average it out. No column offsets measurable: zeros.
    """
    import scipy.linalg
    import scipy.sparse

    f = np.asarray(frames, np.float64)
    if f.ndim == 2:
        f = f[None]
    if f.ndim != 3 or f.shape[2] < 3 or not np.all(np.isfinite(f)):
        raise InputError(f"estimate_column_offsets: frames must be finite, [h, w] or [n, h, w], at "
                         f"least 3 px wide, got shape {np.shape(frames)}")
    w = f.shape[2]
    # Mirrored at the frame's sides (y_{-1} = y_1), so the outer columns are measured too.
    g = np.concatenate([f[:, :, 1:2], f, f[:, :, -2:-1]], axis=2)
    d = (g[:, :, 1:-1] - 0.5 * (g[:, :, :-2] + g[:, :, 2:])).transpose(2, 0, 1).reshape(w, -1)
    m = np.median(d, axis=1)
    # Each median's noise variance, (pi / 2) sigma_j^2 / n with sigma_j from the median absolute
    # deviation down the column: large where the scene, not an offset, makes `d` vary.
    sigma = 1.4826 * np.median(np.abs(d - m[:, None]), axis=1)
    noise = np.maximum(sigma, 1e-6) ** 2 * np.pi / 2.0 / d.shape[1]
    # White offsets of variance v give var(L c) = 1.5 v (the mean of (1 - cos w)^2); robust
    # spreads, so columns of scene structure do not count as offsets.
    var_c = ((1.4826 * np.median(np.abs(m - np.median(m)))) ** 2 - float(np.median(noise))) / 1.5
    if not var_c > 0:
        return np.zeros(w)
    # (L c)_j = c_j - (c_{j-1} + c_{j+1}) / 2, mirrored at the sides: rows 0 and w-1 are
    # c_0 - c_1 and c_{w-1} - c_{w-2}. The Wiener estimate minimises
    # sum_j (L c - m)_j^2 / noise_j + |c|^2 / var_c: (L^T N^-1 L + I / var_c) c = L^T N^-1 m,
    # a banded system.
    off = np.full(w - 1, -0.5)
    lower, upper = off.copy(), off.copy()
    lower[-1] = upper[0] = -1.0  # lap[w-1, w-2] and lap[0, 1]
    lap = scipy.sparse.diags([lower, np.ones(w), upper], [-1, 0, 1], format="csr")
    weighted = lap.T @ scipy.sparse.diags(1.0 / noise)
    normal = (weighted @ lap + scipy.sparse.identity(w) / var_c).todia()
    band = np.stack([np.concatenate([np.zeros(2 - k), normal.diagonal(2 - k)]) for k in range(3)])
    offsets = scipy.linalg.solveh_banded(band, weighted @ m)
    return offsets - np.median(offsets)


def remove_column_offsets(frame: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """`frame` (`[h, w]` or `[h, w, c]`) less its columns' `offsets` `[w]`, clipped to `[0, 1]`,
    float32."""
    f = np.asarray(frame, np.float32)
    o = np.asarray(offsets, np.float32)
    if o.shape != (f.shape[1],):
        raise InputError(f"column offsets: {o.shape} for a frame {f.shape[1]} px wide")
    return np.clip(f - (o[:, None] if f.ndim == 3 else o), 0.0, 1.0)


def frame_noise_model(noise, shape: tuple[int, int], rng: np.random.Generator):
    """The simulators' frame noise: a function adding `noise` to a frame of `shape` (`[h, w]`
    or `[h, w, c]`): Gaussian of std `noise` for a float (0: none), or the `ApsNoise` model with
    one fixed pattern, drawn here, for every frame it is applied to; draws from `rng`."""
    if isinstance(noise, ApsNoise):
        pattern = noise.fixed_pattern(tuple(shape[:2]), rng)
        return lambda frame: noise.apply(frame, pattern, rng)
    if noise > 0:
        return lambda frame: frame + rng.normal(0.0, noise, frame.shape)
    return lambda frame: frame


def describe_frame_noise(noise) -> float | dict:
    """`frame_noise` as a simulation's `params` record it: the std, or the APS model's fields."""
    return dataclasses.asdict(noise) if isinstance(noise, ApsNoise) else float(noise)
