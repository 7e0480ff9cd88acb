"""Synthetic blurred frames for the deconvolution tests and benchmark (host-side numpy).

A stand-in for the full simulator (`jaxdeblur.simulate`): motion kernels rasterised from
circle, wave and spiral displacement paths in the convention of `docs/contract.md`, and frames
blurred from a LARGER sharp image by valid-mode convolution, so that the frame's border carries
real scene content (a camera sees the scene beyond the frame, not zeros).

`path_kernel` splats the path's time samples themselves (equal mass per sample), where
`jaxdeblur.rasterise_kernel` splats segment midpoints: the two differ by up to 0.5 % of the
kernel's peak, so the test frames and the benchmark's calibration keep this one.
"""

import numpy as np
import scipy.signal


def _unit_path(pattern: str, s: np.ndarray) -> np.ndarray:
    """`[n, 2]` (x, y) of the built-in shapes (those of `jaxdeblur.simulate`), unscaled."""
    if pattern == "circle":  # three quarters of a turn
        th = 1.5 * np.pi * s
        return np.stack([np.cos(th), np.sin(th)], 1)
    if pattern == "wave":  # drift along x plus one period of a sine along y
        return np.stack([s, 0.15 * np.sin(2 * np.pi * s)], 1)
    if pattern == "spiral":  # one turn, radius 0.5 -> 1.5
        r = 0.5 + s
        return np.stack([r * np.cos(2 * np.pi * s), r * np.sin(2 * np.pi * s)], 1)
    if pattern == "line":  # one-sided: nothing moves before mid-exposure
        return np.stack([np.maximum(s - 0.5, 0.0), 0.35 * np.maximum(s - 0.5, 0.0)], 1)
    raise ValueError(f"unknown pattern {pattern!r}")


def path_kernel(pattern: str, length: float, *, samples: int = 4000) -> np.ndarray:
    """Blur kernel of a displacement path `length` px long over the exposure.

    Shapes as `jaxdeblur.simulate` draws its window paths (taken here as the content's
    displacement, i.e. mirrored, which does not matter for a test kernel): `"circle"` (3/4 of
    a turn), `"wave"` (drift along x plus one sine period along y, amplitude 0.15 of the drift),
    `"spiral"` (one turn, radius growing 0.5 -> 1.5 of its mean); and `"line"`, one-sided
    (still for the first half of the exposure, then moving right and down), so that a flipped
    kernel convention shows up as a shift. The path `d(s)`, `s` in `[0, 1]` uniform in time, is shifted so that `d(1/2) = 0`
    (mid-exposure) and splatted bilinearly, equal mass per time sample, at
    `K[k//2 + dy, k//2 + dx]`.

    Returns: `[k, k]` float32, odd `k`, non-negative, sums to 1.
    """
    s = np.linspace(0.0, 1.0, samples)
    d = _unit_path(pattern, s)
    d = d * (length / np.sum(np.hypot(*np.diff(d, axis=0).T)))
    d = d - np.array([np.interp(0.5, s, d[:, 0]), np.interp(0.5, s, d[:, 1])])
    r = int(np.ceil(np.abs(d).max())) + 1
    k = 2 * r + 1
    kern = np.zeros((k, k), np.float64)
    col = d[:, 0] + r
    row = d[:, 1] + r
    c0 = np.floor(col).astype(int)
    r0 = np.floor(row).astype(int)
    fc = col - c0
    fr = row - r0
    for dr, dc, wgt in (
        (0, 0, (1 - fr) * (1 - fc)),
        (0, 1, (1 - fr) * fc),
        (1, 0, fr * (1 - fc)),
        (1, 1, fr * fc),
    ):
        np.add.at(kern, (r0 + dr, c0 + dc), wgt)
    return (kern / kern.sum()).astype(np.float32)


def blurred_frame(
    big: np.ndarray, kernel: np.ndarray, shape: tuple[int, int] = (240, 320), *, offset=(0, 0)
) -> tuple[np.ndarray, np.ndarray]:
    """(blurred, sharp) frames of `shape` from the larger image `big` ([H, W] or [H, W, 3]).

    `blurred = convolve2d(big, K, "valid")` over a `(h + k - 1) x (w + k - 1)` window of `big`
    at `offset`, and `sharp` is the window's centre crop: exactly `convolve2d(sharp, K, "same")`
    of the blur model of `docs/contract.md`, with the scene (not zeros) beyond the frame.
    """
    h, w = shape
    k = kernel.shape[0]
    c = k // 2
    r0, c0 = offset
    win = np.asarray(big, np.float64)[r0 : r0 + h + k - 1, c0 : c0 + w + k - 1]
    if win.shape[0] != h + k - 1 or win.shape[1] != w + k - 1:
        raise ValueError(f"source image too small for a {shape} frame and a {k}-px kernel")
    if win.ndim == 2:
        blurred = scipy.signal.fftconvolve(win, kernel, mode="valid")
    else:
        blurred = np.stack(
            [scipy.signal.fftconvolve(win[..., i], kernel, mode="valid") for i in range(3)], -1
        )
    sharp = win[c : c + h, c : c + w]
    return blurred.astype(np.float32), sharp.astype(np.float32)


def degrade(frame: np.ndarray, noise: float, *, bits: int = 8, seed: int = 0) -> np.ndarray:
    """Gaussian sensor noise of std `noise`, clipping to `[0, 1]` and `bits`-bit quantisation."""
    rng = np.random.default_rng(seed)
    out = np.clip(frame + noise * rng.standard_normal(frame.shape), 0.0, 1.0)
    levels = 2**bits - 1
    return (np.round(out * levels) / levels).astype(np.float32)
