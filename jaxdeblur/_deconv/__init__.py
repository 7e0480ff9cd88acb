"""Non-blind deconvolution: `deconvolve(image, kernel, *, method=..., config=...)`.

Methods (all on the enlarged latent grid with an unknown boundary, `_fft.py`; grey or colour,
one kernel for all channels):

- `"cho"`: Cho, Wang, Lee 2011, outlier-robust EM with a hyper-Laplacian prior (`ChoConfig`).
- `"hyperlaplacian"`: Krishnan and Fergus 2009, half-quadratic splitting
  (`HyperLaplacianConfig`).
- `"wiener"`: Tikhonov-gradient Wiener filter (`WienerConfig`).
- `"rl"`: Richardson-Lucy (`RichardsonLucyConfig`).

Host-side steps (validation, the noise estimate that sets `lam`/`sigma` when the config leaves
them `None`, zero-padding the kernel to the largest size its FFT grid allows) happen in
`deconvolve`; the solve itself is one jitted program per (method, frame shape, FFT grid, static
config fields), reused across the frames of a recording.
"""


import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._errors import InputError
from . import _fft
from ._cho import ChoConfig as ChoConfig, cho
from ._hyperlaplacian import HyperLaplacianConfig as HyperLaplacianConfig, hyper_laplacian
from ._noise import estimate_noise as estimate_noise, resolve as _resolve
from ._rl import RichardsonLucyConfig as RichardsonLucyConfig, richardson_lucy
from ._wiener import WienerConfig as WienerConfig, wiener

METHODS = {
    "cho": (ChoConfig, cho),
    "hyperlaplacian": (HyperLaplacianConfig, hyper_laplacian),
    "wiener": (WienerConfig, wiener),
    "rl": (RichardsonLucyConfig, richardson_lucy),
}

DeconvConfig = ChoConfig | HyperLaplacianConfig | WienerConfig | RichardsonLucyConfig


def _apply(method: str, image, kernel, config):
    """One frame's solve (traceable; `_solve` is its jitted form, `_batch` vmaps it)."""
    fn = METHODS[method][1]
    if image.ndim == 2:
        return fn(image, kernel, config)
    return jax.vmap(fn, in_axes=(2, None, None), out_axes=2)(image, kernel, config)


@eqx.filter_jit
@eqx.debug.assert_max_traces(max_traces=None)  # counts traces (tests guard retracing)
def _solve(method: str, image, kernel, config):
    return _apply(method, image, kernel, config)


def num_traces() -> int:
    """How many times the jitted solve has been traced (one per new shape or static config)."""
    return eqx.debug.get_num_traces(_solve)


def _check_image(image) -> np.ndarray:
    try:
        a = np.asarray(image)
    except Exception as e:  # e.g. a ragged list
        raise InputError(f"image: cannot be read as an array ({e})") from None
    if a.dtype == np.uint8 or a.dtype == np.uint16:
        a = a.astype(np.float32) / np.iinfo(a.dtype).max
    elif a.dtype.kind != "f":
        raise InputError(f"image: expected a float array in [0, 1] (or uint8/uint16), got dtype {a.dtype}")
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (1, 3, 4)):
        raise InputError(f"image: expected shape [h, w] or [h, w, 3], got {a.shape}")
    if min(a.shape[:2]) < 2:
        raise InputError(f"image: too small ({a.shape})")
    if not np.all(np.isfinite(a)):
        raise InputError("image: contains NaN or inf")
    lo, hi = float(a.min()), float(a.max())
    # Float frames are in [0, 1] (CONTRACT.md); a little noise below 0 or above 1 is fine, a
    # 0..255 frame passed as float is not.
    if lo < -0.5 or hi > 1.5:
        raise InputError(f"image: float values must be in [0, 1], found [{lo:.3g}, {hi:.3g}]")
    return a.astype(np.float32)


def _check_kernel(kernel) -> np.ndarray:
    try:
        k = np.asarray(kernel, dtype=np.float64)
    except Exception as e:
        raise InputError(f"kernel: cannot be read as a float array ({e})") from None
    if k.ndim != 2:
        raise InputError(f"kernel: must be 2-D, got shape {k.shape}")
    if k.size == 0:
        raise InputError("kernel: is empty")
    if k.shape[0] % 2 == 0 or k.shape[1] % 2 == 0:
        raise InputError(
            f"kernel: sides must be odd (K[k//2, k//2] is zero displacement), got {k.shape}"
        )
    if not np.all(np.isfinite(k)):
        raise InputError("kernel: contains NaN or inf")
    total = k.sum()
    if k.min() < -1e-6 * max(k.max(), 0.0) or not total > 0:
        raise InputError(f"kernel: must be non-negative with a positive sum (min {k.min():.3g})")
    return np.maximum(k, 0.0) / total


def _check_method(method: str, config):
    """The method's config (its defaults for `None`); `InputError` for a bad method/config."""
    if method not in METHODS:
        raise InputError(f"deconvolve: unknown method {method!r}; choose one of {sorted(METHODS)}")
    cls = METHODS[method][0]
    if config is None:
        return cls()
    if not isinstance(config, cls):
        raise InputError(
            f"deconvolve: method {method!r} takes a {cls.__name__}, got {type(config).__name__}"
        )
    return config


def _pad_kernel(k: np.ndarray, frame_shape) -> np.ndarray:
    """Square, odd, zero-padded (centred) to the largest size its FFT grid allows."""
    side = _fft.padded_kernel_size(frame_shape, max(k.shape))
    pr, pc = (side - k.shape[0]) // 2, (side - k.shape[1]) // 2
    return np.pad(k, ((pr, pr), (pc, pc))).astype(np.float32)


def deconvolve(
    image: Float[ArrayLike, "h w *c"],
    kernel: Float[ArrayLike, "k k"],
    *,
    method: str = "cho",
    config: DeconvConfig | None = None,
) -> Float[Array, "h w *c"]:
    """Non-blind deconvolution of a blurred frame with a known blur kernel.

    Args:
        image: `[h, w]` or `[h, w, c]` float in `[0, 1]` (uint8/uint16 are scaled to it): the
            blurred frame. Colour channels share the kernel.
        kernel: `[k, k]` (odd sides) non-negative PSF in the CONTRACT.md convention
            (`blurred = scipy.signal.convolve2d(sharp, kernel, "same")`, `K[k//2, k//2]` is zero
            displacement); normalised to sum 1 here.
        method: `"cho"`, `"hyperlaplacian"`, `"wiener"` or `"rl"`.
        config: the method's config (`ChoConfig`, ...); `None` for the defaults. Fields left
            `None` (`lam`, `sigma`) are set from `estimate_noise(image, kernel)` by the measured
            rules.

    Returns:
        `[h, w]` or `[h, w, c]` float32 in `[0, 1]`: the sharp frame at mid-exposure.

    Raises:
        InputError: a bad image, kernel, method or config.
    """
    config = _check_method(method, config)
    img = _check_image(image)
    k = _pad_kernel(_check_kernel(kernel), img.shape[:2])
    config = _resolve(method, config, lambda: estimate_noise(img, k))
    return _solve(method, jnp.asarray(img), jnp.asarray(k), config)


__all__ = [
    "ChoConfig",
    "HyperLaplacianConfig",
    "RichardsonLucyConfig",
    "WienerConfig",
    "deconvolve",
    "estimate_noise",
]

