"""Image and kernel quality metrics (host-side, numpy and scikit-image).

`psnr` and `ssim` wrap scikit-image's implementations with `data_range=1` (images are float
in `[0, 1]`, docs/contract.md) and an optional border crop; `kernel_ncc` scores a blur kernel
against the true one at zero shift, so that a kernel of the right shape but the wrong centring
(e.g. not aligned with mid-exposure) scores low. `edge_agreement` needs no reference image: it
scores an image's edges against the events fired around an instant (real recordings).
"""

import numpy as np
import skimage.metrics

from ._errors import InputError


def _pair(image, reference, border: int, name: str):
    a = np.asarray(image, np.float64)
    b = np.asarray(reference, np.float64)
    if a.shape != b.shape:
        raise InputError(f"{name}: image shape {a.shape} differs from reference shape {b.shape}")
    if a.ndim not in (2, 3):
        raise InputError(f"{name}: expected [h, w] or [h, w, c] images, got shape {a.shape}")
    if border < 0 or 2 * border >= min(a.shape[:2]):
        raise InputError(f"{name}: border {border} px leaves nothing of a {a.shape[:2]} image")
    if border:
        a = a[border:-border, border:-border]
        b = b[border:-border, border:-border]
    return a, b


def psnr(image, reference, *, border: int = 0) -> float:
    """Peak signal-to-noise ratio in dB, peak 1.

    Args:
        image, reference: `[h, w]` or `[h, w, c]` float in `[0, 1]`, same shape.
        border: px cropped from every side before scoring (0: the full frame).
    """
    a, b = _pair(image, reference, border, "psnr")
    return float(skimage.metrics.peak_signal_noise_ratio(b, a, data_range=1.0))


def ssim(image, reference, *, border: int = 0) -> float:
    """Structural similarity (scikit-image defaults: 7x7 uniform window), data range 1.

    Args:
        image, reference: `[h, w]` or `[h, w, c]` float in `[0, 1]`, same shape (colour:
            the mean over channels).
        border: px cropped from every side before scoring.
    """
    a, b = _pair(image, reference, border, "ssim")
    channel_axis = -1 if a.ndim == 3 else None
    return float(
        skimage.metrics.structural_similarity(b, a, data_range=1.0, channel_axis=channel_axis)
    )


def _centre_pad(k: np.ndarray, rows: int, cols: int) -> np.ndarray:
    pr, pc = (rows - k.shape[0]) // 2, (cols - k.shape[1]) // 2
    return np.pad(k, ((pr, rows - k.shape[0] - pr), (pc, cols - k.shape[1] - pc)))


def kernel_ncc(k_est, k_true) -> float:
    """Normalised cross-correlation of two blur kernels at zero shift, in `[0, 1]` for non-negative kernels.

    Both are zero-padded, centred (their centre pixels `K[k//2, k//2]`, zero displacement,
    coincide), to a common odd size; then `sum(a b) / (||a|| ||b||)`. No mean removal: the
    score then does not depend on how much zero padding either kernel carries (a kernel's mean
    is about `1 / k^2`, so the two forms differ little). No search over shifts: a kernel that is
    right in shape but displaced scores low on purpose.

    Args:
        k_est, k_true: 2-D non-negative arrays with odd sides (docs/contract.md kernels).
    """
    a = np.asarray(k_est, np.float64)
    b = np.asarray(k_true, np.float64)
    for name, k in (("k_est", a), ("k_true", b)):
        if k.ndim != 2 or k.shape[0] % 2 == 0 or k.shape[1] % 2 == 0:
            raise InputError(f"kernel_ncc: {name} must be 2-D with odd sides, got {k.shape}")
    rows = max(a.shape[0], b.shape[0])
    cols = max(a.shape[1], b.shape[1])
    a = _centre_pad(a, rows, cols)
    b = _centre_pad(b, rows, cols)
    den = np.linalg.norm(a) * np.linalg.norm(b)
    return float(np.sum(a * b) / den) if den > 0 else 0.0


def edge_agreement(image, events, t_mid: float, half_window: float, *, sigma: float = 1.0,
                   border: int = 4) -> float:
    """How well an image's edges agree with the events fired around one instant: the Pearson
    correlation, over the frame less `border` px, between the image's gradient magnitude and
    the count image of the events of `[t_mid - half_window, t_mid + half_window)` s, both
    smoothed by a Gaussian of `sigma` px. A no-reference score for a restored frame against its
    input (the sharp frame at `t_mid` has its edges where those events fired; a blurred frame
    spreads them, ringing and ghost edges add gradient where none fired). It rewards
    smoothness too: a denoised frame scores higher than a noisy one with the same edges.

    Args:
        image: `[h, w]` or `[h, w, 3]` float in `[0, 1]`; resampled (area) to the event
            sensor's size when it differs.
        events: an `Events` packet holding the instant.
        t_mid: s; half_window: s (> 0).
    """
    import cv2
    import scipy.ndimage
    import skimage.color

    if not half_window > 0:
        raise InputError(f"edge_agreement: half_window must be positive, got {half_window}")
    img = np.asarray(image, np.float64)
    if img.ndim == 3:
        img = skimage.color.rgb2gray(img)
    w, h = events.sensor_size
    if img.shape != (h, w):
        img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    sl = events.time_slice(t_mid - half_window, t_mid + half_window)
    counts = np.zeros((h, w), np.float64)
    np.add.at(counts, (np.asarray(sl.y, np.intp), np.asarray(sl.x, np.intp)), 1.0)
    counts = scipy.ndimage.gaussian_filter(counts, sigma)
    grad = scipy.ndimage.gaussian_gradient_magnitude(img, sigma)
    a = grad[border:h - border, border:w - border].ravel()
    b = counts[border:h - border, border:w - border].ravel()
    if a.std() == 0 or b.std() == 0:
        return 0.0
    return float(np.corrcoef(a, b)[0, 1])
