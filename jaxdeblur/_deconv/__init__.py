"""Non-blind deconvolution: `deconvolve(image, kernel, *, method=Cho(...))`.

Methods are equinox Modules holding their own settings, subclasses of `AbstractDeconvolver`
(`_method.py`); all four built-in ones solve on the enlarged latent grid with an unknown
boundary (`_fft.py`), grey or colour, one kernel for all channels:

- `Cho`: Cho, Wang, Lee 2011, outlier-robust EM with a hyper-Laplacian prior.
- `HyperLaplacian`: Krishnan and Fergus 2009, half-quadratic splitting.
- `Wiener`: Tikhonov-gradient Wiener filter.
- `RichardsonLucy`: Richardson-Lucy.

The compatibility form names a method by string plus a matching config,
`deconvolve(image, kernel, method="cho", config=ChoConfig(...))`; `ChoConfig`,
`HyperLaplacianConfig`, `WienerConfig` and `RichardsonLucyConfig` are the same classes as
`Cho`, ... under their older names, so both forms run the same program and give the same image.

Host-side steps (validation, the noise estimate that sets `lam`/`sigma` when the method leaves
them `None`, zero-padding the kernel to the largest size its FFT grid allows) happen in
`deconvolve`; the solve itself is one jitted program per (method class, static fields, frame
shape, FFT grid), reused across the frames of a recording.
"""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._errors import InputError
from .._image import as_float_image
from . import _fft
from ._cho import Cho as Cho, ChoConfig as ChoConfig, cho
from ._hyperlaplacian import (
    HyperLaplacian as HyperLaplacian,
    HyperLaplacianConfig as HyperLaplacianConfig,
    hyper_laplacian,
)
from ._method import AbstractDeconvolver as AbstractDeconvolver
from ._noise import estimate_noise as estimate_noise
from ._rl import RichardsonLucy as RichardsonLucy, RichardsonLucyConfig as RichardsonLucyConfig, richardson_lucy
from ._wiener import Wiener as Wiener, WienerConfig as WienerConfig, wiener

# The names of the string form (CLI `--deconv`, sweep grids, JSON reports) -> method classes.
METHODS: dict[str, type[AbstractDeconvolver]] = {
    "cho": Cho,
    "hyperlaplacian": HyperLaplacian,
    "wiener": Wiener,
    "rl": RichardsonLucy,
}
# The compatibility names of the classes, as the string form's error messages say them.
CONFIG_NAMES = {
    "cho": "ChoConfig",
    "hyperlaplacian": "HyperLaplacianConfig",
    "wiener": "WienerConfig",
    "rl": "RichardsonLucyConfig",
}

DeconvConfig = Cho | HyperLaplacian | Wiener | RichardsonLucy

__all__ = [
    "AbstractDeconvolver",
    "Cho",
    "ChoConfig",
    "HyperLaplacian",
    "HyperLaplacianConfig",
    "RichardsonLucy",
    "RichardsonLucyConfig",
    "Wiener",
    "WienerConfig",
    "as_method",
    "deconvolve",
    "estimate_noise",
]


def as_method(
    method: AbstractDeconvolver | str | None,
    config: AbstractDeconvolver | None = None,
    *,
    where: str = "deconvolve",
) -> AbstractDeconvolver:
    """The method object for `method`: an `AbstractDeconvolver` as it is; a name of `METHODS`
    with an optional matching `config` (the compatibility form: `config`, or the class's
    defaults); `None` as the name `"cho"` (so `config=ChoConfig(...)` alone still works).

    Raises:
        InputError: an unknown name, a config of another method, a config beside a method
            object, or something that is neither a name nor a method object; the message starts
            with `where`.
    """
    if method is None:
        method = "cho"
    if isinstance(method, AbstractDeconvolver):
        if config is not None:
            raise InputError(
                f"{where}: a config goes only with a method name (the compatibility form, e.g. "
                f"'cho' with ChoConfig()); a method object such as {type(method).__name__}(...) "
                f"holds its own settings"
            )
        return method
    if isinstance(method, str):
        if method not in METHODS:
            raise InputError(f"{where}: unknown method {method!r}; choose one of {sorted(METHODS)}")
        cls = METHODS[method]
        if config is None:
            return cls()
        if not isinstance(config, cls):
            raise InputError(
                f"{where}: method {method!r} takes a {CONFIG_NAMES[method]}, got {type(config).__name__}"
            )
        return config
    if isinstance(method, type) and issubclass(method, AbstractDeconvolver):
        raise InputError(f"{where}: method must be an instance, e.g. {method.__name__}(), not the class")
    raise InputError(
        f"{where}: method must be a deconvolution method (an AbstractDeconvolver such as Cho()) "
        f"or one of {sorted(METHODS)}, got {type(method).__name__}"
    )


def apply_method(
    method: AbstractDeconvolver, image: Float[Array, "h w *c"], kernel: Float[Array, "k k"]
) -> Float[Array, "h w *c"]:
    """One frame's solve, every channel with the same kernel (traceable: `solve_frame` is its
    jitted form, `_batch` vmaps it over frames)."""
    if image.ndim == 2:
        return method.solve(image, kernel)
    return jax.vmap(lambda y: method.solve(y, kernel), in_axes=2, out_axes=2)(image)


@eqx.filter_jit
@eqx.debug.assert_max_traces(max_traces=None)  # counts traces (tests guard retracing)
def solve_frame(
    image: Float[Array, "h w *c"], kernel: Float[Array, "k k"], method: AbstractDeconvolver
) -> Float[Array, "h w *c"]:
    """`apply_method` jitted: one program per method class, static fields and shapes."""
    return apply_method(method, image, kernel)


def num_traces() -> int:
    """How many times the jitted solve has been traced (one per new shape or static setting)."""
    return eqx.debug.get_num_traces(solve_frame)


def check_kernel(kernel) -> np.ndarray:
    """The kernel as float64, clipped at 0 and normalised to sum 1; `InputError` if it is not
    2-D with odd sides, finite, non-negative with a positive sum."""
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


def with_edges(method: AbstractDeconvolver, edges, frame_shape: tuple[int, int]) -> AbstractDeconvolver:
    """`method` holding the edge map `edges` (`[h, w]`, the frame's shape) for its edge prior;
    unchanged when `edges` is `None`. `InputError` for a method without an edge prior, a map of
    the wrong shape, or values outside `[0, 1]`."""
    if edges is None:
        return method
    if not isinstance(method, Cho):
        raise InputError(f"edges: only Cho has an event edge prior, not {type(method).__name__}")
    e = np.asarray(edges, np.float32)
    if e.shape != tuple(frame_shape):
        raise InputError(f"edges: the map is {e.shape}, the frame {tuple(frame_shape)}")
    if not (np.all(np.isfinite(e)) and e.min() >= 0.0 and e.max() <= 1.0):
        raise InputError("edges: values must lie in [0, 1]")
    return dataclasses.replace(method, edges=jnp.asarray(e))


def with_kernel_samples(method: AbstractDeconvolver, samples, side: int) -> AbstractDeconvolver:
    """`method` holding the draws `samples` (`[s, k, k]`, odd sides up to `side`) of an
    uncertain kernel, each normalised and zero-padded (centred) to `side`; unchanged when
    `samples` is `None`. `InputError` for a method other than Cho or a bad draw."""
    if samples is None:
        return method
    if not isinstance(method, Cho):
        raise InputError(f"kernel_samples: only Cho takes an uncertain kernel, not {type(method).__name__}")
    draws = list(samples)
    if not draws:
        raise InputError("kernel_samples: no draws")
    out = []
    for i, k in enumerate(draws):
        try:
            k = check_kernel(k)
        except InputError as e:
            raise InputError(f"kernel_samples[{i}]: {str(e).removeprefix('kernel: ')}") from None
        if max(k.shape) > side:
            raise InputError(f"kernel_samples[{i}]: {k.shape} is larger than the kernel's padded {side}x{side}")
        out.append(centre_pad(k, side))
    return dataclasses.replace(method, kernel_samples=jnp.asarray(np.stack(out).astype(np.float32)))


def centre_pad(k: np.ndarray, side: int) -> np.ndarray:
    """`k` (odd sides up to `side`) zero-padded, centred, to `[side, side]`: the same PSF
    (`K[k//2, k//2]` stays zero displacement)."""
    pr, pc = (side - k.shape[0]) // 2, (side - k.shape[1]) // 2
    return np.pad(k, ((pr, pr), (pc, pc)))


def pad_kernel(k: np.ndarray, frame_shape) -> np.ndarray:
    """`[s, s]` float32: `k` zero-padded (centred) to the largest odd side `s` its FFT grid for
    a `frame_shape = (h, w)` frame allows, so kernels of nearby sizes share one program."""
    side = _fft.padded_kernel_size(frame_shape, max(k.shape))
    return centre_pad(k, side).astype(np.float32)


def deconvolve(
    image: Float[ArrayLike, "h w *c"],
    kernel: Float[ArrayLike, "k k"],
    *,
    method: AbstractDeconvolver | str | None = None,
    config: DeconvConfig | None = None,
    edges: Float[ArrayLike, "h w"] | None = None,
    kernel_samples: Float[ArrayLike, "s k k"] | None = None,
) -> Float[Array, "h w *c"]:
    """Non-blind deconvolution of a blurred frame with a known blur kernel.

    Arguments:
        image: `[h, w]` or `[h, w, c]` float in `[0, 1]` (uint8/uint16 are scaled to it): the
            blurred frame. Colour channels share the kernel.
        kernel: `[k, k]` (odd sides) non-negative PSF in the convention of `docs/contract.md`
            (`blurred = scipy.signal.convolve2d(sharp, kernel, "same")`, `K[k//2, k//2]` is
            zero displacement); normalised to sum 1 here.
        method: the method with its settings: `Cho(...)`, `HyperLaplacian(...)`,
            `Wiener(...)`, `RichardsonLucy(...)` or any `AbstractDeconvolver`; `None`
            (default) is `Cho()`. Settings left `None` (`lam`, `sigma`) are set from
            `estimate_noise(image, kernel)` by the rules of
            docs/calibration.md#noise-adaptive-regularisation. Compatibility form: a name,
            `"cho"`, `"hyperlaplacian"`, `"wiener"` or `"rl"` (or `None` for `"cho"`), with
            `config` its settings.
        config: with a method name (or `None`) only: that method's settings (`ChoConfig`,
            ...: the same classes as `Cho`, ...); `None` for the defaults.
        edges: `[h, w]` edge map in `[0, 1]` for Cho's event edge prior (`Cho(edge_prior=...)`,
            `event_edge_map`); `None`: the plain prior.
        kernel_samples: `[s, k', k']` equally likely draws of an uncertain kernel (Cho only;
            odd sides no larger than `kernel`'s, which then sets the grid and the noise
            estimate): the data term becomes the expected misfit over the draws, the blur
            their mean plus their spectral variance (`_deconv/_cho.py`;
            docs/algorithms.md#do-no-harm). `None`: `kernel` is exact.

    Returns:
        `[h, w]` or `[h, w, c]` float32 in `[0, 1]`: the sharp frame at mid-exposure.

    Raises:
        InputError: a bad image, kernel, method, config or edge map.
    """
    method = as_method(method, config)
    img = as_float_image(image, "image")
    k = pad_kernel(check_kernel(kernel), img.shape[:2])
    method = with_edges(method.resolve(lambda: estimate_noise(img, k)), edges, img.shape[:2])
    method = with_kernel_samples(method, kernel_samples, k.shape[0])
    return solve_frame(jnp.asarray(img), jnp.asarray(k), method)
