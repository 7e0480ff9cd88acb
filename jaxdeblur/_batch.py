"""Many frames per compiled program: kernel estimation and deconvolution batched over frames,
and sharded over devices.

`estimate_kernels` stacks the windows of `B` frames `[B, N, L]` at one padded length `L` (the
batch's bucket, or at least `min_length`, so that every batch of a recording can share one `L`
and one compiled program) and solves them with one `jax.jit` of `jax.vmap(estimate_windows)`.
`B` is padded up to a fixed `batch_size` with empty frames (count 0 in every window; they are
dropped, never passed to `finish_estimate`), so a final partial batch does not recompile.

With more than one device the frames axis is sharded: the stacked arrays are placed with
`NamedSharding(Mesh(devices, ("frames",)), PartitionSpec("frames"))`, one compiled program for
all devices, `B` padded to a multiple of the device count, outputs gathered to the host. The
deconvolution runs under `jax.shard_map` (each device solves its `B / n_devices` frames, no
communication). The estimator cannot (lineax 0.1.1 rejects BFGS's identity operator inside
`shard_map`): it is `jax.jit` with the frames axis constrained on its inputs and outputs, and the
partitioner keeps everything per device except the FFTs of the correlation start, which it
gathers (three all-gathers of the coarse `[B, N]` start canvases per call, and one all-reduce of
each solver loop's "any window still running" flag, so all devices step together).

On CPU, vmapping frames is slower than looping over them in the steady state (the vmapped
solver loops run until the slowest of all `B N` windows stops, and padding to the batch's
bucket adds work); its gain is one compile for a recording instead of one per bucket, and the
frames axis to shard (docs/calibration.md#one-device-frame-by-frame).

Equal to the per-frame functions: each frame gets the PRNG key `estimate_kernel` uses, and its
sub-pixel jitter and event subsets depend only on its own windows (one key per window, subsets
spread over each window's own count), so a frame padded into a batch beyond its own bucket gives
its per-frame result (bitwise on the tested frames; in general to float32 rounding of the vmapped
sums).

`deconvolve_batch` vmaps one method's solve over frames of one shape, each with its own
noise-adaptive `lam`/`sigma` (resolved on the host per frame, then stacked so the method's array
leaves carry a frames axis; its static fields stay in the program); kernels are zero-padded to
the batch's largest odd size (the same PSF, centred) and then to the size their FFT grid
allows, as `deconvolve` does for one.
"""

import functools
import time
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ._compile import jit
from ._config import core_config
from ._deconv import (
    AbstractDeconvolver,
    DeconvConfig,
    apply_method,
    as_method,
    centre_pad,
    check_kernel,
    estimate_noise,
    pad_kernel,
    solve_frame,
    with_edges,
    with_kernel_samples,
)
from ._image import as_float_image
from ._custom_types import ArrayLike, Float
from ._errors import InputError
from ._estimate import (
    Exposure,
    KernelConfig,
    KernelEstimate,
    WindowSolution,
    estimate_windows,
    finish_estimate,
    frame_key,
    prepare_exposure,
)
from ._events import Events
from ._windows import Windows, bucket_length, pad_windows

AXIS = "frames"


# --------------------------------------------------------------------------------------------
# Devices and placement.


def _device_tuple(devices) -> tuple:
    devs = tuple(jax.devices() if devices is None else devices)
    if not devs:
        raise InputError("devices: need at least one device")
    return devs


@functools.lru_cache(maxsize=None)
def _mesh(devices: tuple) -> Mesh:
    return Mesh(np.array(devices, dtype=object), (AXIS,))


def place(tree, devices=None, *, replicated: bool = False):
    """Put a pytree of arrays on `devices`: split along the leading (frames) axis, or
    `replicated` on every device; one device: committed to it."""
    devs = _device_tuple(devices)
    if len(devs) == 1:
        return jax.device_put(tree, devs[0])
    spec = PartitionSpec() if replicated else PartitionSpec(AXIS)
    return jax.device_put(tree, NamedSharding(_mesh(devs), spec))


def _round_up(n: int, multiple: int) -> int:
    return -(-n // multiple) * multiple


def _batch_size(n_items: int, batch_size: int | None, n_devices: int) -> int:
    if batch_size is not None and batch_size < 1:
        raise InputError(f"batch_size must be at least 1, got {batch_size}")
    b = max(n_items, 1) if batch_size is None else int(batch_size)
    return _round_up(b, n_devices)


# --------------------------------------------------------------------------------------------
# Kernel estimation.


@eqx.debug.assert_max_traces(max_traces=None)  # counts traces (tests guard retracing)
def _estimate_frames(windows: Windows, config: KernelConfig, key) -> WindowSolution:
    """`estimate_windows` vmapped over a leading frames axis (`[B, N, L]` windows), one key."""
    return jax.vmap(estimate_windows, in_axes=(0, None, None))(windows, config, key)


def num_traces() -> int:
    """How many times the batched estimator has been traced (one per new `[B, N, L]`,
    sensor size, static config or device set)."""
    return eqx.debug.get_num_traces(_estimate_frames)


def _sharded(fn, devices: tuple):
    """`fn` with its inputs and outputs constrained to the frames axis split over `devices`."""
    split = NamedSharding(_mesh(devices), PartitionSpec(AXIS))

    def sharded(*args):
        return jax.lax.with_sharding_constraint(fn(*args), split)

    return sharded


@functools.lru_cache(maxsize=None)
def _estimator(devices: tuple):
    fn = _estimate_frames
    if len(devices) > 1:
        # The partitioner splits the frames axis (not `jax.shard_map`: inside it, lineax 0.1.1
        # rejects BFGS's identity operator, whose output structure carries the manual mesh
        # sharding and its input structure not). It keeps every op per device except the FFTs of
        # the correlation start, which it gathers (it does not split an FFT's batch axis): three
        # all-gathers of `[B, N]` coarse canvases (1/4 resolution) per call.
        fn = _sharded(fn, devices)
    return jit(fn)


def solve_frames(windows: Windows, config: KernelConfig, *, devices=None) -> WindowSolution:
    """The jitted core over a batch of frames: `[B, N, L]` windows in, `[B, N, ...]` device
    arrays out (sharded over the frames axis with more than one device; `B` must then be a
    multiple of the device count). Every frame gets the key `estimate_kernel` uses."""
    devs = _device_tuple(devices)
    if windows.x.shape[0] % len(devs):
        raise InputError(f"{windows.x.shape[0]} frames do not split over {len(devs)} devices")
    windows = place(windows, devs)
    config, key = place((core_config(config), frame_key(config)), devs, replicated=True)
    return _estimator(devs)(windows, config, key)


def stack_windows(windows: Sequence[Windows], length: int, batch: int) -> Windows:
    """Stack frames' windows `[B, N, L]`, each zero-padded (polarity 0: no votes) to `length`
    (`pad_windows`), and pad to `batch` frames with empty ones (count 0)."""
    if not windows:
        raise InputError("no frames to stack")
    n = windows[0].n_windows
    sensor = windows[0].sensor_size
    for w in windows:
        if w.sensor_size != sensor:
            raise InputError(f"frames of one batch must share a sensor size: {w.sensor_size} != {sensor}")
        if w.n_windows != n or w.length > length:
            raise InputError("frames of one batch must have the same window count and fit the length")
    padded = [pad_windows(w, length) for w in windows]
    empty = batch - len(padded)
    out = {name: np.concatenate([np.stack([np.asarray(getattr(w, name), np.float32) for w in padded]),
                                 np.zeros((empty, n, length), np.float32)]) for name in ("x", "y", "s", "p")}
    count = np.concatenate([np.stack([np.asarray(w.count) for w in padded]), np.zeros((empty, n), np.int32)])
    return Windows(**out, count=count.astype(np.int32), sensor_size=sensor)


def estimate_kernels(
    items: Sequence[tuple[Events, float, float]],
    *,
    config: KernelConfig = KernelConfig(),
    devices=None,
    batch_size: int | None = None,
    min_length: int | None = None,
) -> list[KernelEstimate]:
    """`estimate_kernel` for many exposures, `batch_size` frames per compiled call.

    Arguments:
        items: `(events, t_begin, t_end)` per frame (times in s, as `estimate_kernel`); all
            with the same sensor size.
        config: estimator settings (one for all frames).
        devices: devices to shard the frames over (default `jax.devices()`).
        batch_size: frames per call (rounded up to a multiple of the device count); the last
            batch is padded with empty frames. `None`: one batch of all items.
        min_length: pad every window to at least this many events (rounded up to a bucket):
            one length for a whole recording means one compiled program for it.

    Returns:
        One `KernelEstimate` per item, in order. `timings["solve"]` is the frame's share of its
        batch's solve (`timings["solve_batch"]`: the whole batch, any compile included).

    Raises:
        InputError: as `estimate_kernel` (the message names the frame index), or frames with
            different sensor sizes.
    """
    items = list(items)
    if not items:
        return []
    devs = _device_tuple(devices)
    prepared: list[Exposure] = []
    for i, item in enumerate(items):
        try:
            events, t_begin, t_end = item
            prepared.append(prepare_exposure(events, t_begin, t_end, config))
        except InputError as e:
            raise InputError(f"frame {i}: {e}") from None
        except (TypeError, ValueError) as e:
            raise InputError(f"frame {i}: expected (events, t_begin, t_end), {e}") from None
    batch = _batch_size(len(items), batch_size, len(devs))
    out: list[KernelEstimate] = []
    for start in range(0, len(prepared), batch):
        chunk = prepared[start : start + batch]
        length = max(ex.windows.length for ex in chunk)
        length = bucket_length(max(length, int(min_length or 0)))
        stacked = stack_windows([ex.windows for ex in chunk], length, batch)
        t0 = time.perf_counter()
        sol = jax.device_get(jax.block_until_ready(solve_frames(stacked, config, devices=devs)))
        elapsed = time.perf_counter() - t0
        for j, exposure in enumerate(chunk):
            timings = dict(exposure.timings, solve=elapsed / len(chunk), solve_batch=elapsed)
            own = jax.tree.map(lambda a: a[j], sol)
            out.append(finish_estimate(own, exposure, config, timings))
    return out


# --------------------------------------------------------------------------------------------
# Deconvolution.


@eqx.debug.assert_max_traces(max_traces=None)
def _deconvolve_frames(images, kernels, methods: AbstractDeconvolver):
    """One method's solve vmapped over frames: `[B, h, w(, c)]` images, `[B, k, k]` kernels,
    the method with a leading `[B]` axis on its array leaves (one resolved method per frame)."""
    return jax.vmap(lambda im, k, m: apply_method(m, im, k))(images, kernels, methods)


def num_deconv_traces() -> int:
    """How many times the batched deconvolution has been traced."""
    return eqx.debug.get_num_traces(_deconvolve_frames)


@functools.lru_cache(maxsize=None)
def deconvolver(devices: tuple):
    """The jitted batched deconvolution for `devices` (frames split over them when several)."""
    fn = _deconvolve_frames
    if len(devices) > 1:
        # Each device runs the vmapped solve on its own frames (the partitioner would gather
        # the batched FFTs onto every device instead: it does not split an FFT's batch axis).
        spec = PartitionSpec(AXIS)
        fn = jax.shard_map(fn, mesh=_mesh(devices), in_specs=spec, out_specs=spec)
    return eqx.filter_jit(fn)


def prepare_deconvolution(
    images: Sequence[Float[ArrayLike, "h w *c"]], kernels: Sequence[Float[ArrayLike, "k k"]],
    method: AbstractDeconvolver | str | None, config: DeconvConfig | None = None,
    edges: Sequence[Float[ArrayLike, "h w"]] | None = None,
    kernel_samples: Sequence[Float[ArrayLike, "s k k"]] | None = None,
) -> tuple[Float[np.ndarray, "b h w *c"], Float[np.ndarray, "b k k"], list[AbstractDeconvolver]]:
    """Host step of `deconvolve_batch`: checked float32 images `[B, h, w(, c)]`, kernels padded
    to one size `[B, k, k]`, and each frame's resolved method (noise-adaptive fields set, and
    its edge map and kernel draws when `edges`, `kernel_samples` are given). `method`, `config`,
    `edges`, `kernel_samples`: as `deconvolve` (one edge map, one set of draws per frame)."""
    method = as_method(method, config, where="deconvolve_batch")
    imgs = []
    for i, im in enumerate(images):
        try:
            imgs.append(as_float_image(im, "image"))
        except InputError as e:
            raise InputError(f"frame {i}: {e}") from None
    if len(kernels) != len(imgs):
        raise InputError(f"deconvolve_batch: {len(imgs)} images but {len(kernels)} kernels")
    if not imgs:
        raise InputError("deconvolve_batch: no images")
    if any(im.shape != imgs[0].shape for im in imgs):
        raise InputError(
            f"deconvolve_batch: frames of one batch must share a shape, got "
            f"{sorted({im.shape for im in imgs})}"
        )
    ks = []
    for i, k in enumerate(kernels):
        try:
            ks.append(check_kernel(k))
        except InputError as e:
            raise InputError(f"frame {i}: {e}") from None
    # Zero padding around a centred kernel is the same PSF: pad all to the largest odd side,
    # then to the side its FFT grid allows (one grid, one program, for the batch).
    side = max(max(k.shape) for k in ks)
    shape = imgs[0].shape[:2]
    padded = []
    for k in ks:
        padded.append(pad_kernel(centre_pad(k, side), shape))
    methods = [method.resolve(functools.partial(estimate_noise, im, k)) for im, k in zip(imgs, padded)]
    if edges is not None:
        if len(edges) != len(imgs):
            raise InputError(f"deconvolve_batch: {len(imgs)} images but {len(edges)} edge maps")
        methods = [with_edges(m, e, shape) for m, e in zip(methods, edges)]
    if kernel_samples is not None:
        if len(kernel_samples) != len(imgs):
            raise InputError(f"deconvolve_batch: {len(imgs)} images but {len(kernel_samples)} sets of kernel draws")
        methods = [with_kernel_samples(m, d, padded[0].shape[0]) for m, d in zip(methods, kernel_samples)]
    return np.stack(imgs), np.stack(padded), methods


def deconvolve_batch(
    images: Float[ArrayLike, "b h w *c"] | Sequence[Float[ArrayLike, "h w *c"]],
    kernels: Sequence[Float[ArrayLike, "k k"]],
    *,
    method: AbstractDeconvolver | str | None = None,
    config: DeconvConfig | None = None,
    devices=None,
    batch_size: int | None = None,
    vmap: bool | None = None,
    edges: Sequence[Float[ArrayLike, "h w"]] | None = None,
    kernel_samples: Sequence[Float[ArrayLike, "s k k"]] | None = None,
) -> Float[np.ndarray, "b h w *c"]:
    """`deconvolve` for many frames of one shape, each with its own kernel.

    Arguments:
        images: `[B, h, w]` or `[B, h, w, c]` (or a sequence of frames), float in `[0, 1]`
            (uint8/uint16 scaled), as `deconvolve`.
        kernels: `B` kernels (odd sides, any sizes).
        method, config: as `deconvolve` (a method object such as `Cho(...)`, `None` for
            `Cho()`, or the compatibility form: a name and its config); settings left `None` (`lam`, `sigma`)
            are set per frame from its own noise level.
        devices: devices to shard the frames over (default `jax.devices()`).
        batch_size: frames per call (rounded up to a multiple of the device count; the last
            call is padded with copies of its first frame). `None`: all in one.
        vmap: one device only: `True` vmaps the frames in one program, `False` loops over them
            with `deconvolve`'s program. `None` (default) loops: faster on CPU
            (docs/calibration.md#one-device-frame-by-frame). With several devices the frames always run as one
            sharded program.
        edges: one `[h, w]` edge map per frame for Cho's event edge prior (as `deconvolve`).
        kernel_samples: one `[s, k', k']` set of draws per frame of its uncertain kernel (as
            `deconvolve`; one `s` for the batch).

    Returns:
        `[B, h, w(, c)]` float32 numpy array in `[0, 1]`, equal to `deconvolve` of each frame
        with its kernel zero-padded to the batch's largest kernel side.
    """
    imgs, ks, methods = prepare_deconvolution(list(images), list(kernels), method, config,
                                              None if edges is None else list(edges),
                                              None if kernel_samples is None else list(kernel_samples))
    devs = _device_tuple(devices)
    n = imgs.shape[0]
    if len(devs) == 1 and not vmap:
        dev = devs[0]
        out = [
            solve_frame(jax.device_put(imgs[i], dev), jax.device_put(ks[i], dev),
                        jax.device_put(methods[i], dev))
            for i in range(n)
        ]
        return np.stack(jax.device_get(jax.block_until_ready(out)))
    batch = _batch_size(n, batch_size, len(devs))
    fn = deconvolver(devs)
    out = []
    for start in range(0, n, batch):
        idx = list(range(start, min(start + batch, n)))
        idx = idx + [idx[0]] * (batch - len(idx))
        stacked = jax.tree.map(lambda *a: jnp.stack(a), *[methods[i] for i in idx])
        args = place((imgs[idx], ks[idx], stacked), devs)
        res = jax.device_get(jax.block_until_ready(fn(*args)))
        out.append(np.asarray(res)[: min(batch, n - start)])
    return np.concatenate(out)
