"""Frame noise level (host-side numpy) and the noise-adaptive parameter rules (each method's
`resolve` applies its rule to the settings left `None`).

The rules map the estimated noise standard deviation of the BLURRED frame (read with the
kernel's help, see `estimate_noise`) to the regularisation weight of each method. Their constants come from the sweep that
`python benchmarks/deconvolution.py` runs (section "Noise-adaptive defaults" of
`benchmarks/results/deconvolution.md`; docs/calibration.md#noise-adaptive-regularisation).
"""

import dataclasses

import numpy as np
import scipy.fft


def estimate_noise(image, kernel=None) -> float:
    """Standard deviation of additive white noise in a blurred frame, intensity units.

    Args:
        image: `[h, w]` or `[h, w, c]` float in `[0, 1]`. Colour: the mean over channels.
        kernel: the frame's blur kernel (docs/contract.md convention), optional. With it, the noise
            is read where the kernel has removed the signal: the median periodogram of the
            (Hann-windowed) frame over the frequencies where `|H| < 0.02`, which for white noise
            is `sigma^2 ln 2` times the window's energy. More accurate than the
            wavelet estimate below on textured frames (docs/calibration.md#estimate_noise). Without a kernel, or when fewer than 256
            frequencies qualify (a nearly sharp frame), the wavelet estimate is used.

    The wavelet estimate: robust spread of the finest diagonal Haar coefficients (the band
    `skimage.restoration.estimate_sigma` reads), Donoho's MAD (median / 0.6745) refined by a
    3-sigma clipped RMS, because 8-bit data make the coefficients take only multiples of 1/510
    and the median alone jumps between those.
    """
    a = np.asarray(image, np.float64)
    if a.ndim == 2:
        a = a[..., None]
    if kernel is not None:
        spectral = _spectral_noise(a, np.asarray(kernel, np.float64))
        if spectral is not None:
            return spectral
    return _wavelet_noise(a)


def _spectral_noise(a: np.ndarray, kernel: np.ndarray, threshold: float = 0.02):
    h, w = a.shape[:2]
    if kernel.shape[0] > h or kernel.shape[1] > w:
        return None
    # float32 scipy.fft: a few ms on a 346x260 frame (numpy's float64 path took twice that).
    padded = np.zeros((h, w), np.float32)
    padded[: kernel.shape[0], : kernel.shape[1]] = kernel / kernel.sum()
    select = np.abs(scipy.fft.rfft2(padded)) < threshold
    select[0, 0] = False
    if select.sum() < 256:
        return None
    win = np.outer(np.hanning(h), np.hanning(w)).astype(np.float32)
    energy = float(np.sum(win.astype(np.float64) ** 2))
    sigmas = []
    for ch in np.moveaxis(a, -1, 0):
        ch = ch.astype(np.float32)
        power = np.abs(scipy.fft.rfft2((ch - ch.mean()) * win)[select]).astype(np.float64) ** 2
        sigmas.append(np.sqrt(np.median(power) / np.log(2.0) / energy))
    return float(np.mean(sigmas))


def _wavelet_noise(a: np.ndarray) -> float:
    h, w = (a.shape[0] // 2) * 2, (a.shape[1] // 2) * 2
    a = a[:h, :w]
    # Orthonormal 2-D Haar HH band: (a - b - c + d) / 2 keeps white noise's std unchanged.
    hh = (a[0::2, 0::2] - a[0::2, 1::2] - a[1::2, 0::2] + a[1::2, 1::2]) / 2.0
    sigmas = []
    for ch in np.moveaxis(hh, -1, 0):
        v = np.abs(ch.ravel())
        s = np.median(v) / 0.6745
        # A Gaussian clipped at +-3 sigma keeps 97.33 % of its variance.
        for _ in range(4):
            if s <= 0:
                s = np.sqrt(np.mean(v**2))
                continue
            s = np.sqrt(np.mean(v[v < 3.0 * s] ** 2) / 0.9733)
        sigmas.append(s)
    return float(np.mean(sigmas))


# (estimated noise std, best lam) per method, from `benchmarks/deconvolution.py --only
# calibration` (scenes other than the test scenes); interpolated log-log and clamped at the ends
# (docs/calibration.md#noise-adaptive-regularisation). For Cho, lam is close to 0.2 x noise from 0.003 up.
_PAPER_SIGMA = 5.0 / 255.0

CHO_LAM = ((0.0003, 5e-5), (0.0012, 1e-4), (0.0028, 5e-4), (0.0052, 1e-3), (0.0101, 2e-3),
           (0.0199, 5e-3))
HL_LAM = ((0.0003, 1e-5), (0.0012, 3e-5), (0.0028, 1e-4), (0.0052, 2e-4), (0.0101, 3.5e-4),
          (0.0199, 1e-3))
WIENER_LAM = ((0.0012, 1e-3), (0.0028, 1.5e-3), (0.0052, 3e-3), (0.0101, 1e-2), (0.0199, 3e-2))
LAM_TABLES = {"cho": CHO_LAM, "hyperlaplacian": HL_LAM, "wiener": WIENER_LAM}


def loglinear(noise: float, table: tuple[tuple[float, float], ...]) -> float:
    """Piecewise log-log interpolation of `table` ((noise, value), ...), clamped at the ends."""
    xs = np.log([max(n, 1e-12) for n, _ in table])
    ys = np.log([v for _, v in table])
    return float(np.exp(np.interp(np.log(max(noise, 1e-12)), xs, ys)))


def cho_sigma(noise: float) -> float:
    """Inlier std: the paper's 5/255, widened for frames noisier than that allows.

    Insensitive where there are no outliers (docs/calibration.md#cho-sigma); the widening keeps pixels a few noise std off the fit from
    being called outliers once the noise exceeds 5/255 / 2.
    """
    return max(_PAPER_SIGMA, 2.0 * noise)


def flat_threshold(noise: float) -> float:
    """Cho's flat-region threshold: the local standard deviation below which the blurred frame
    counts as flat. Shan et al.'s 5/255 for a clean frame; three times the noise once that is
    higher, so that a flat region's own noise (local standard deviation about `noise`) stays
    flat."""
    return max(_PAPER_SIGMA, 3.0 * noise)


def with_lam(method, noise, rule):
    """`method` with its `lam` set to `loglinear(noise(), rule)` when left `None` (the
    `resolve` of the methods with one noise-adaptive weight)."""
    if method.lam is not None:
        return method
    return dataclasses.replace(method, lam=loglinear(noise(), rule))
