"""The imperative wrapper: one frame end to end, and whole recordings.

`deblur` joins the kernel estimator (`estimate_kernel`) and the non-blind deconvolution
(`deconvolve`); `deblur_recording` streams every APS frame of a recording through it, in
batches, with optional fusion of restored neighbours. Both are host-side orchestration around
the jitted core.
"""

import dataclasses
import functools
import json
import pathlib
import platform
import time
import typing
from collections.abc import Sequence
from typing import Any

import equinox as eqx
import numpy as np

from ._status import FrameStatus
from ._batch import deconvolve_batch, estimate_kernels
from ._calibration import CameraCalibration
from ._deconv import METHODS as DECONV_METHODS, AbstractDeconvolver, Cho, as_method, deconvolve
from ._deconv._field import deconvolve_field
from ._aps import estimate_column_offsets, remove_column_offsets
from ._edges import event_edge_map
from ._errors import InputError
from ._estimate import KernelConfig, KernelEstimate, padded_window_length
from ._events import Events
from ._image import as_float_image, luminance
from ._kernel import rasterise_kernel
from ._metrics import edge_agreement
from ._select import MOTIONS, Selection, check_intrinsics, estimate_with_motion
from ._uncertainty import KernelUncertainty, estimate_uncertainty


#: `DeblurConfig.column_noise` choices.
COLUMN_NOISE = ("off", "remove")
#: `DeblurConfig.kernel_uncertainty` choices.
KERNEL_UNCERTAINTY = ("off", "events")


def uses_uncertainty(config: "DeblurConfig") -> bool:
    """Whether `deblur` deconvolves with draws of the kernel (`_uncertainty.py`)."""
    return config.kernel_uncertainty != "off" or config.length_uncertainty > 0.0


class DeblurConfig(eqx.Module):
    """Settings of `deblur`.

    Attributes:
        kernel: kernel estimator settings (`KernelConfig`).
        deconv: the non-blind deconvolution method with its settings, an `AbstractDeconvolver`:
            `Cho()` (the default, noise-adaptive), `Wiener(...)`, `HyperLaplacian(...)`,
            `RichardsonLucy(...)` or a user's own. Compatibility form, converted here as
            `deconvolve` does: a name, "cho", "wiener", "hyperlaplacian" or "rl" (or `None` for
            "cho"), with `deconv_config` its settings (`ChoConfig(...)`, ...; `None` for the
            defaults). The stored `deconv` is always the method object.
        method: "ours" (kernel from events + deconvolution) or "edi" (the EDI baseline).
        frame_scale: frame pixels per event pixel (hybrid rigs); the kernel is resampled by it.
        time_offset: frame clock minus event clock, s (added to the event clock to get the
            frame's).
        motion: the motion model (`_select.MOTIONS`): `"translation"` (default: one kernel,
            `kernel.motion_model` as given), `"rotation"` (the camera turning: a kernel field,
            deconvolved patch-wise), `"affine"` (a first-order image-plane field), or
            `"auto"` (translation unless a rotation clearly fits better and blurs the frame
            unevenly; docs/algorithms.md#model-selection).
        intrinsics: `(fx, fy, cx, cy)` px of the event camera for `"rotation"`/`"auto"`, or a
            `CameraCalibration` (`read_calibration`: a DV calibration file; the events' sensor
            must be the one it calibrates); None assumes a `DEFAULT_FOV_DEG` field of view
            (with a warning).
        column_noise: `"off"` (default) or `"remove"`: the frame's column offsets (an APS
            sensor's column fixed-pattern noise, `estimate_column_offsets` on its luminance)
            are subtracted before deconvolution (docs/algorithms.md#aps-frame-noise).
        kernel_uncertainty: `"off"` (default) or `"events"`: the kernel's error is read off
            two splits of the sensor into halves, each half estimating it alone
            (`_uncertainty.split_half_errors`; four more kernel solves), and Cho deconvolves
            with the resulting draws of the kernel (their expected misfit:
            docs/algorithms.md#do-no-harm).
        length_uncertainty: `f >= 0`, a prior relative error of the trajectory's length: the
            draws also scale it by `1 + f z` (`_uncertainty.LENGTH_NODES`; 0 = none).
        Both need Cho; neither applies to a kernel field (`motion` other than translation).
    """

    kernel: KernelConfig
    deconv: AbstractDeconvolver
    method: str = eqx.field(static=True)
    frame_scale: float = eqx.field(static=True)
    time_offset: float = eqx.field(static=True)
    motion: str = eqx.field(static=True)
    intrinsics: tuple[float, float, float, float] | CameraCalibration | None = eqx.field(static=True)
    column_noise: str = eqx.field(static=True)
    kernel_uncertainty: str = eqx.field(static=True)
    length_uncertainty: float = eqx.field(static=True)

    def __init__(
        self,
        kernel: KernelConfig = KernelConfig(),
        deconv: AbstractDeconvolver | str | None = None,
        deconv_config: AbstractDeconvolver | None = None,
        method: str = "ours",
        frame_scale: float = 1.0,
        time_offset: float = 0.0,
        motion: str = "translation",
        intrinsics=None,
        column_noise: str = "off",
        kernel_uncertainty: str = "off",
        length_uncertainty: float = 0.0,
    ):
        if isinstance(deconv, str) and deconv not in DECONV_METHODS:
            raise InputError(f"unknown deconvolution method {deconv!r}; choose one of {sorted(DECONV_METHODS)}")
        self.kernel = kernel
        self.deconv = as_method(deconv, deconv_config, where="DeblurConfig")
        self.method = method
        self.frame_scale = frame_scale
        self.time_offset = time_offset
        self.motion = motion
        self.intrinsics = None if intrinsics is None else check_intrinsics(intrinsics)
        self.column_noise = column_noise
        self.kernel_uncertainty = kernel_uncertainty
        self.length_uncertainty = float(length_uncertainty)

    def __check_init__(self):
        if self.method not in ("ours", "edi"):
            raise InputError(f"unknown method {self.method!r}; choose 'ours' or 'edi'")
        if self.column_noise not in COLUMN_NOISE:
            raise InputError(f"unknown column noise handling {self.column_noise!r}; choose one of {', '.join(COLUMN_NOISE)}")
        if self.kernel_uncertainty not in KERNEL_UNCERTAINTY:
            raise InputError(f"unknown kernel uncertainty {self.kernel_uncertainty!r}; choose one of {', '.join(KERNEL_UNCERTAINTY)}")
        if not (np.isfinite(self.length_uncertainty) and self.length_uncertainty >= 0.0):
            raise InputError(f"length uncertainty must be a finite fraction >= 0, got {self.length_uncertainty}")
        if uses_uncertainty(self) and not isinstance(self.deconv, Cho):
            raise InputError(f"a kernel's uncertainty enters Cho's data term; it does not go with {self.deconv.name}")
        if self.motion not in MOTIONS:
            raise InputError(f"unknown motion model {self.motion!r}; choose one of {', '.join(MOTIONS)}")
        if not (np.isfinite(self.frame_scale) and self.frame_scale > 0):
            raise InputError(f"frame scale must be positive, got {self.frame_scale}")


@dataclasses.dataclass(frozen=True)
class DeblurResult:
    """Result of `deblur`.

    Attributes:
        image: the restored frame, float32 in [0, 1], the input frame's shape.
        kernel_estimate: the estimator's output (event-pixel units); None for EDI.
        kernel: the PSF that was deconvolved with (resampled by `frame_scale`).
        status: `FrameStatus.DEBLURRED` ("deblurred"), or `FrameStatus.NO_MOTION` ("no_motion":
            no window showed measurable motion, or too few events: the frame is passed through
            unchanged).
        timings: seconds per stage.
        edi_threshold: the contrast threshold EDI chose (EDI only).
        selection: `motion="auto"` only: why the model was chosen (`_select.Selection`).
        edge_agreement: deblurred frames only: `{"input": a, "output": b, "half_window_s": h}`,
            the no-reference score `jaxdeblur.edge_agreement` of the input and of the restored
            frame against the events of mid-exposure +- h (`EDGE_HALF_WINDOW` of the
            exposure); a restoration scoring below its input is suspect (ringing, ghost edges,
            a wrong kernel), though the score also rewards smoothness (docs/algorithms.md).
        uncertainty: the draws of the kernel that Cho averaged over (event px; `kernel` is
            their mean), with `kernel_uncertainty="events"` or `length_uncertainty > 0`; None
            otherwise.
    """

    image: np.ndarray
    kernel_estimate: KernelEstimate | None
    kernel: np.ndarray | None
    status: str
    timings: dict[str, float]
    edi_threshold: float | None = None
    edge_agreement: dict[str, float] | None = None
    selection: Selection | None = None
    uncertainty: KernelUncertainty | None = None


#: Half the slice of events `deblur` scores its input and output against, as a share of the
#: exposure (a few pixels of motion at the blur lengths the estimator handles).
EDGE_HALF_WINDOW = 0.04


def check_frame(
    frame, events: Events, scale: float, *, sensor_note: str | None = None, sensor_stated: bool = False
) -> np.ndarray:
    """The frame as float32 `[h, w]` or `[h, w, 3]` (`as_float_image`: uint8/uint16 scaled to
    `[0, 1]`), checked against the event sensor's size times `scale`; `InputError` otherwise.

    `sensor_note` says where the sensor size came from when the event file stores none (e.g.
    "events.h5 stores no sensor size; inferred 338x260 from the largest event coordinates");
    the error then leads with it. Without it, and unless `sensor_stated` (the size is known to
    come from the file or the user), a sensor exactly as large as the largest event
    coordinates + 1 that fits inside the frame is named as possibly inferred.
    """
    frame = as_float_image(frame, "frame", channels=(3,), min_side=1, check_range=False)
    expected = (round(events.height * scale), round(events.width * scale))
    if frame.shape[:2] != expected:
        fh, fw = frame.shape[:2]
        fits = scale == 1.0 and events.width <= fw and events.height <= fh
        if sensor_note is not None:
            advice = f"pass --sensor-size {fw} {fh}, or " if fits else "pass "
            raise InputError(f"{sensor_note}; the frame is {fw}x{fh}: {advice}--frame-scale if the frame camera differs")
        hint = "" if scale != 1.0 else " (pass --frame-scale / frame_scale for a separate frame camera)"
        if fits and not sensor_stated and len(events) and (int(events.x.max()) + 1, int(events.y.max()) + 1) == events.sensor_size:
            hint = (f"; it equals the largest event coordinates + 1, as read for a file that stores no "
                    f"sensor size: for a {fw}x{fh} event sensor pass --sensor-size {fw} {fh} / "
                    f"read_events(..., sensor_size=({fw}, {fh})), or --frame-scale / frame_scale "
                    f"for a separate frame camera")
        raise InputError(
            f"frame is {fw}x{fh} but the event sensor is "
            f"{events.width}x{events.height} at frame scale {scale:g}{hint}"
        )
    return frame


def deblur(
    events: Events, frame, t_begin: float, t_end: float, *, config: DeblurConfig = DeblurConfig(),
    min_length: int | None = None, column_offsets: np.ndarray | None = None,
) -> DeblurResult:
    """Deblur one frame from the events of its exposure.

    Args:
        events: the event packet (t in s on the event clock); may extend beyond the exposure.
        frame: `[h, w]` or `[h, w, 3]`, float in [0, 1] (uint8/uint16 are scaled), the event
            sensor's size times `config.frame_scale`.
        t_begin, t_end: the exposure on the frame's clock, s.
        config: `DeblurConfig`.
        min_length: as `estimate_kernel` (one padded window length, one compiled estimator,
            for all the frames of a recording).
        column_offsets: `[w]` with `config.column_noise="remove"`: the sensor's column offsets
            (`estimate_column_offsets` of several frames); `None` reads them off this frame.

    Returns:
        A `DeblurResult`. With no measurable motion the frame is returned unchanged.
    """
    frame = check_frame(frame, events, config.frame_scale)
    t0, t1 = float(t_begin) - config.time_offset, float(t_end) - config.time_offset
    timings: dict[str, float] = {}
    if config.method == "edi":
        from ._baselines.edi import edi

        if config.frame_scale != 1.0:
            raise InputError("EDI needs the frame on the event sensor's pixel grid (frame scale 1)")
        start = time.perf_counter()
        image, c = edi(events, frame, t0, t1)
        timings["edi"] = time.perf_counter() - start
        return DeblurResult(image, None, None, FrameStatus.DEBLURRED, timings, edi_threshold=c)

    start = time.perf_counter()
    estimate, selection = estimate_with_motion(
        events, t0, t1, config=config.kernel, motion=config.motion, intrinsics=config.intrinsics,
        min_length=min_length)
    timings.update({f"kernel_{k}": v for k, v in estimate.timings.items()})
    if selection is not None:
        timings["kernel_total"] = time.perf_counter() - start  # both candidates
    if not estimate.motion:
        return DeblurResult(frame, estimate, estimate.kernel, FrameStatus.NO_MOTION, timings,
                            selection=selection)
    kernel = estimate.kernel
    if config.frame_scale != 1.0:
        if estimate.field is not None:
            raise InputError("a kernel field needs the frame on the event sensor's pixel grid (frame scale 1)")
        kernel = rasterise_kernel(estimate.trajectory.displacements * config.frame_scale)
    uncertainty, samples = None, None
    if uses_uncertainty(config) and estimate.field is None:
        start = time.perf_counter()
        uncertainty, kernel, samples = uncertain_kernel(events, t0, t1, estimate, config, min_length)
        timings["uncertainty"] = time.perf_counter() - start
    start = time.perf_counter()
    observed = without_column_offsets(frame, column_offsets) if config.column_noise == "remove" else frame
    if estimate.field is not None:
        image = deconvolve_field(observed, estimate.field, method=config.deconv)
    else:
        edges = frame_edge_map(events, estimate, frame.shape[:2], t0, t1) if uses_edge_prior(config) else None
        image = np.asarray(deconvolve(observed, kernel, method=config.deconv, edges=edges, kernel_samples=samples))
    timings["deconvolve"] = time.perf_counter() - start
    return DeblurResult(image, estimate, kernel, FrameStatus.DEBLURRED, timings,
                        edge_agreement=edge_scores(events, frame, image, t0, t1),
                        selection=selection, uncertainty=uncertainty)


def without_column_offsets(frame: np.ndarray, offsets: np.ndarray | None = None) -> np.ndarray:
    """`frame` (`[h, w]` or `[h, w, 3]`) less the column `offsets` `[w]` (`None`: read off its
    luminance)."""
    return remove_column_offsets(frame, estimate_column_offsets(luminance(frame)) if offsets is None else offsets)


def uncertain_kernel(events: Events, t_begin: float, t_end: float, estimate: KernelEstimate,
                     config: DeblurConfig, min_length: int | None) -> tuple[KernelUncertainty, np.ndarray, np.ndarray]:
    """`estimate_uncertainty` of a translation estimate with `config`'s settings (exposure on the
    event clock, s), with its mean kernel `[k, k]` and draws `[S, k, k]` on the frame's grid."""
    unc = estimate_uncertainty(events, t_begin, t_end, estimate, config=config.kernel,
                               split_half=config.kernel_uncertainty == "events",
                               length_fraction=config.length_uncertainty, min_length=min_length)
    return (unc, *unc.kernels(config.frame_scale))


def uses_edge_prior(config: DeblurConfig) -> bool:
    """Whether the deconvolution asks for the events' edge map (`Cho(edge_prior > 0)`)."""
    return isinstance(config.deconv, Cho) and float(config.deconv.edge_prior) > 0.0


def frame_edge_map(events: Events, estimate: KernelEstimate, frame_shape: tuple[int, int],
                   t_begin: float, t_end: float) -> np.ndarray:
    """`[h, w]` the events' edge map (`event_edge_map` along the estimated trajectory),
    resampled to the frame's pixel grid when the frame camera's differs."""
    edges = event_edge_map(events, estimate.trajectory.times, estimate.trajectory.displacements,
                           t_begin, t_end)
    if edges.shape != tuple(frame_shape):
        import cv2

        edges = np.clip(cv2.resize(edges, frame_shape[::-1], interpolation=cv2.INTER_LINEAR), 0.0, 1.0)
    return edges


def edge_scores(events: Events, frame, image, t_begin: float, t_end: float) -> dict[str, float]:
    """`DeblurResult.edge_agreement` of a frame and its restoration (exposure on the event
    clock, s)."""
    h = EDGE_HALF_WINDOW * (t_end - t_begin)
    mid = 0.5 * (t_begin + t_end)
    return {"input": edge_agreement(frame, events, mid, h), "output": edge_agreement(image, events, mid, h),
            "half_window_s": h}


def deblur_batch(
    items: Sequence[tuple[Events, object, float, float]],
    *,
    config: DeblurConfig | None = None,
    devices=None,
    batch_size: int | None = None,
    min_length: int | None = None,
    column_offsets: np.ndarray | None = None,
) -> list[DeblurResult]:
    """`deblur` for many frames: kernels by `estimate_kernels`, then `deconvolve_batch`
    of the frames that show motion (the others pass through unchanged, status "no_motion").

    Arguments:
        items: `(events, frame, t_begin, t_end)` per frame, as `deblur` (frame clock, s).
        config: `DeblurConfig` (default: its defaults). `method="edi"`, and a motion other
            than `"translation"` (a kernel field per frame), run `deblur` per frame.
        devices, batch_size, min_length: as `estimate_kernels` (deconvolution batches hold up
            to `batch_size` motion frames of one shape).
        column_offsets: as `deblur` (one sensor's, for every frame).

    Returns:
        One `DeblurResult` per item, in order; `timings` hold the frame's share of its batches
        (`kernel_solve`, `deconvolve`) and the batch totals (`kernel_solve_batch`,
        `deconvolve_batch`).
    """
    config = DeblurConfig() if config is None else config
    items = list(items)
    if config.method == "edi" or config.motion != "translation":
        return [deblur(ev, fr, t0, t1, config=config, min_length=min_length, column_offsets=column_offsets)
                for ev, fr, t0, t1 in items]
    frames = []
    for i, (events, frame, _, _) in enumerate(items):
        try:
            frames.append(check_frame(frame, events, config.frame_scale))
        except InputError as e:
            raise InputError(f"frame {i}: {e}") from None
    off = config.time_offset
    estimates = estimate_kernels(
        [(ev, float(t0) - off, float(t1) - off) for ev, _, t0, t1 in items],
        config=config.kernel, devices=devices, batch_size=batch_size, min_length=min_length,
    )
    results: list[DeblurResult | None] = [None] * len(items)
    kernels, uncertainties, samples = {}, {}, {}
    for i, est in enumerate(estimates):
        timings = {f"kernel_{k}": v for k, v in est.timings.items()}
        if not est.motion:
            results[i] = DeblurResult(frames[i], est, est.kernel, FrameStatus.NO_MOTION, timings)
            continue
        kernel = est.kernel
        if config.frame_scale != 1.0:
            kernel = rasterise_kernel(est.trajectory.displacements * config.frame_scale)
        if uses_uncertainty(config):
            start = time.perf_counter()
            ev, _, t_begin, t_end = items[i]
            uncertainties[i], kernel, samples[i] = uncertain_kernel(ev, float(t_begin) - off, float(t_end) - off,
                                                                    est, config, min_length)
            timings["uncertainty"] = time.perf_counter() - start
        kernels[i] = (kernel, timings)
    by_shape: dict[tuple, list[int]] = {}
    for i in kernels:
        by_shape.setdefault(frames[i].shape, []).append(i)
    for idx in by_shape.values():
        step = len(idx) if batch_size is None else int(batch_size)
        for start in range(0, len(idx), step):
            part = idx[start : start + step]
            t0 = time.perf_counter()
            edges = ([frame_edge_map(items[i][0], estimates[i], frames[i].shape[:2], float(items[i][2]) - off,
                                     float(items[i][3]) - off) for i in part]
                     if uses_edge_prior(config) else None)
            observed = [without_column_offsets(frames[i], column_offsets) if config.column_noise == "remove"
                        else frames[i] for i in part]
            images = deconvolve_batch(
                observed, [kernels[i][0] for i in part],
                method=config.deconv, devices=devices,
                batch_size=batch_size, edges=edges,
                kernel_samples=[samples[i] for i in part] if samples else None,
            )
            elapsed = time.perf_counter() - t0
            for j, i in enumerate(part):
                kernel, timings = kernels[i]
                timings.update(deconvolve=elapsed / len(part), deconvolve_batch=elapsed)
                events, _, t_begin, t_end = items[i]
                t0, t1 = float(t_begin) - off, float(t_end) - off
                results[i] = DeblurResult(images[j], estimates[i], kernel, FrameStatus.DEBLURRED, timings,
                                          edge_agreement=edge_scores(events, frames[i], images[j], t0, t1),
                                          uncertainty=uncertainties.get(i))
    return results


def versions() -> dict[str, str]:
    """Versions of the pieces that decide the numbers (for reports)."""
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for name in ("jaxdeblur", "jax", "jaxlib", "optimistix", "equinox", "numpy", "scikit-image"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            pass
    return out


def report(result: DeblurResult, *, t_begin: float, t_end: float, config: DeblurConfig, inputs: dict) -> dict:
    """The JSON report of one deblurred frame."""
    out: dict[str, Any] = {
        "inputs": inputs,
        "exposure_s": [float(t_begin), float(t_end)],
        "parameters": {
            "method": config.method,
            "deconv": config.deconv.name,
            "edge_prior": float(config.deconv.edge_prior) if isinstance(config.deconv, Cho) else None,
            "column_noise": config.column_noise,
            "kernel_uncertainty": config.kernel_uncertainty,
            "length_uncertainty": config.length_uncertainty,
            "edge_prior_applied": bool(uses_edge_prior(config) and result.kernel_estimate is not None
                                       and result.kernel_estimate.field is None
                                       and result.status == FrameStatus.DEBLURRED),
            "n_windows": config.kernel.n_windows,
            "window_length_fraction": float(config.kernel.window_length),
            "trajectory": config.kernel.trajectory,
            "pixel_lag": config.kernel.pixel_lag,
            "motion": config.motion,
            "motion_model": (result.kernel_estimate.field.model
                             if result.kernel_estimate is not None and result.kernel_estimate.field is not None
                             else "translation"),
            "intrinsics_px": None if config.intrinsics is None else list(config.intrinsics),
            "calibration": ({"path": config.intrinsics.path, "camera": config.intrinsics.camera}
                            if isinstance(config.intrinsics, CameraCalibration) else None),
            "frame_scale": config.frame_scale,
            "time_offset_s": config.time_offset,
        },
        "status": result.status,
        "timings_s": {k: float(v) for k, v in result.timings.items()},
        "versions": versions(),
    }
    if result.kernel_estimate is not None:
        est = result.kernel_estimate
        out["kernel"] = est.to_report()
        out["trajectory"] = {
            "times_s": est.trajectory.times.tolist(),
            "displacements_px": est.trajectory.displacements.tolist(),
        }
    if result.selection is not None:
        out["motion_selection"] = result.selection.to_report()
    if result.edi_threshold is not None:
        out["edi_threshold"] = result.edi_threshold
    if result.edge_agreement is not None:
        out["edge_agreement"] = dict(result.edge_agreement)
    if result.uncertainty is not None:
        out["kernel_uncertainty"] = result.uncertainty.to_report()
    if result.status == FrameStatus.NO_MOTION:
        out["message"] = "no measurable motion in the exposure: the frame is passed through unchanged"
    return out


def write_json(path, data: dict) -> None:
    from .io import atomic_write

    with atomic_write(path) as tmp:
        pathlib.Path(tmp).write_text(json.dumps(data, indent=2) + "\n")


class _Restored(typing.NamedTuple):
    """One frame of a recording after deblurring (an item of the recording loop)."""

    entry: dict[str, Any]  # its report entry
    image: np.ndarray  # restored (or passed-through) frame
    frame: Any  # the `RecordingFrame`: its events reach the next frame's mid-exposure


def deblur_recording(
    path, out_dir, *, config: DeblurConfig = DeblurConfig(), fuse: int = 0, progress: bool = True,
    frames: tuple[int, int] | None = None, devices=None, batch_size: int | None = None,
    overlap: bool = True,
) -> list[dict]:
    """Deblur every APS frame of a recording (AEDAT4, or the HDF5 recording layout of
    `jaxdeblur.io.write_recording`; or an open `Recording`, such as
    `jaxdeblur.io.open_trigger_recording`'s, which is closed at the end) with the exposure
    times it carries.

    Writes `out_dir/frame_NNNNN.png` (the recording's bit depth is not kept: 8-bit, grey or
    RGB as recorded) and `out_dir/report.json` with one entry per frame. Frames whose exposure
    holds no events, or whose windows show no measurable motion, are written unchanged and
    flagged ("too_few_events", "no_motion"). With `fuse = K > 0`, the K restored neighbours on
    each side are aligned onto each frame and averaged (`jaxdeblur.fusion.fuse`, shifts from
    `fusion.sequence_shifts`); the report says which were used and why others were not.
    Frames passed through undeblurred are never fused in as neighbours.

    The recording is streamed (`open_recording(...).iter_frames`): frames and their events are
    read on demand and a frame is written as soon as it (and, when fusing, its K later
    neighbours) is restored, so memory holds a few frames' events whatever the file's length.

    `devices` (default `jax.devices()`): with one device and no `batch_size`, frames are
    deblurred one at a time (`deblur`; on a CPU this is faster than a vmapped batch:
    `docs/calibration.md#one-device-frame-by-frame`); otherwise `batch_size` frames (default:
    one per device) at a time go through `deblur_batch`, sharded over the devices. Either way
    every frame's windows are padded to the recording's longest window length (a first pass
    over the frames finds it), so the recording compiles the estimator once.

    With `overlap` (default), frames deblurred one at a time are deblurred two at once on two
    threads from the first deblurred frame on (it alone compiles the programs): one frame's
    host-side work (windows, refit, kernel, noise level) and the writing of the last run beside
    the other's compiled solves. The results are those of `overlap=False`, frame by frame.

    With `frames = (start, stop)` only that chunk of the recording is deblurred (frame indices
    as in the whole recording, `stop` exclusive and clipped to the frame count; a chunk of a
    long recording, for one task of a cluster) and its report goes to
    `out_dir/report_frames_{start:05d}_{stop:05d}.json`. Fused neighbours then come from the
    chunk only.

    Returns:
        The per-frame report entries.
    """
    import jax
    from tqdm import tqdm

    from ._recording import Recording, open_recording
    from .io import ImageInfo, write_image

    opened = path if isinstance(path, Recording) else None  # an open recording (e.g. trigger-paired frames)
    path = pathlib.Path(opened.path if opened is not None else path)
    out = pathlib.Path(out_dir)
    devices = tuple(jax.devices() if devices is None else devices)
    batched = len(devices) > 1 or batch_size is not None
    batch_size = len(devices) if batch_size is None else int(batch_size)
    if batch_size < 1:
        raise InputError(f"batch size must be at least 1, got {batch_size}")
    with opened if opened is not None else open_recording(path) as rec:
        if len(rec) == 0:
            raise InputError(f"{path}: the recording holds no APS frames")
        start, stop = (0, len(rec)) if frames is None else (int(frames[0]), min(int(frames[1]), len(rec)))
        if not 0 <= start < stop:
            raise InputError(f"{path}: frame range {tuple(frames)} is empty or outside the recording's "
                             f"{len(rec)} frames")
        exposures = rec.exposures[start:stop]
        duration = float(np.max(exposures[:, 1] - exposures[:, 0]))
        # inter-frame motion in windows as long as the exposure's own
        window = float(np.median(exposures[:, 1] - exposures[:, 0])) / config.kernel.n_windows
        # Each frame's events must hold its estimator windows (they reach past the exposure
        # by (window_length - 1) / 2 of a window; half an exposure is ample) and, when fusing,
        # the span to the next frame's mid-exposure plus a window on either side.
        margin = 0.5 * duration
        if fuse > 0 and len(exposures) > 1:
            mids = exposures.mean(axis=1)
            margin = max(margin, float(np.max(mids[1:] - exposures[:-1, 1])) + 2.0 * window)
        margin += abs(config.time_offset)  # slices are cut on the frame clock
        out.mkdir(parents=True, exist_ok=True)
        like = ImageInfo(8, rec.channels)
        # One padded window length for every frame of the recording: one compiled estimator.
        min_length, offsets = _prescan(rec, start, stop, config, margin)
        items = _restore(rec.iter_frames(start, stop, margin=margin), config, batch_size, devices,
                         batched, min_length, offsets, overlap=overlap)
        items = _fuse_stream(items, fuse, config, window) if fuse > 0 else ((r.entry, r.image) for r in items)
        entries = []
        for entry, image in tqdm(items, total=stop - start, desc=f"deblurring {path.name}", unit="frame",
                                 disable=not progress):
            entry["output"] = f"frame_{entry['frame']:05d}.png"
            write_image(out / entry["output"], image, like=like)
            entries.append(entry)
    name = "report.json" if frames is None else f"report_frames_{start:05d}_{stop:05d}.json"
    write_json(out / name, {"recording": str(path), "frames_range": [start, stop], "fuse": fuse,
                            "frames": entries, "versions": versions()})
    return entries


#: With `column_noise="remove"`, a recording's column offsets are read off this many of its
#: frames, evenly spaced (a moving camera's scene averages out; the offsets are the sensor's).
RECORDING_COLUMN_FRAMES = 32


def _prescan(rec, start: int, stop: int, config: DeblurConfig, margin: float) -> tuple[int, np.ndarray | None]:
    """One pass over frames `start..stop-1` (`iter_frames`, keeping at most
    `RECORDING_COLUMN_FRAMES` luminance images): the longest padded window length among the
    frames that hold events in their exposure (the others are never estimated; every frame
    padded to it, the recording compiles the estimator once), and with
    `config.column_noise="remove"` the sensor's column offsets read off the kept frames."""
    most = 1
    keep = set(np.linspace(start, stop - 1, min(RECORDING_COLUMN_FRAMES, stop - start)).round().astype(int).tolist())
    greys = []
    for fr in rec.iter_frames(start, stop, margin=margin):
        if config.column_noise == "remove" and fr.index in keep:
            greys.append(luminance(as_float_image(fr.image, "frame")))
        t0, t1 = fr.t_begin - config.time_offset, fr.t_end - config.time_offset
        if not np.diff(np.searchsorted(fr.events.t, [t0, t1]))[0]:
            continue
        most = max(most, padded_window_length(fr.events, t0, t1, config.kernel))
    return most, (estimate_column_offsets(np.stack(greys)) if greys else None)


def _restore(stream, config: DeblurConfig, batch_size: int, devices: tuple, batched: bool,
             min_length: int | None, column_offsets: np.ndarray | None = None, *, overlap: bool = False):
    """Deblur a stream of `RecordingFrame`s, `batch_size` at a time (`overlap`: one at a time,
    two in flight, `_overlapped`); yields `_Restored` in order."""
    restore = functools.partial(_restore_batch, config=config, devices=devices, batched=batched,
                                batch_size=batch_size, min_length=min_length, column_offsets=column_offsets)
    if overlap and not batched:
        yield from _overlapped(stream, lambda fr: restore([fr]))
        return
    batch = []
    for fr in stream:
        batch.append(fr)
        if len(batch) == batch_size:
            yield from restore(batch)
            batch = []
    if batch:
        yield from restore(batch)


def _overlapped(stream, restore, depth: int = 2):
    """`restore(frame)` (a list of `_Restored`) for each frame of `stream`, yielded in order,
    with up to `depth` frames in flight on threads (JAX releases the GIL while a compiled
    program runs). Frames go one at a time until one is deblurred, so that its programs are
    compiled once, not by several threads at the same time."""
    from concurrent.futures import ThreadPoolExecutor

    pending: list = []
    warm = False
    with ThreadPoolExecutor(max_workers=depth) as pool:
        for fr in stream:
            pending.append(pool.submit(restore, fr))
            while pending and (len(pending) >= depth or not warm):
                done = pending.pop(0).result()
                warm = warm or any(r.entry["status"] == FrameStatus.DEBLURRED for r in done)
                yield from done
        for job in pending:
            yield from job.result()


def _restore_batch(frames: list, *, config: DeblurConfig, devices: tuple, batched: bool, batch_size: int,
                   min_length, column_offsets=None):
    entries, todo = [], []
    for fr in frames:
        t0, t1 = fr.t_begin - config.time_offset, fr.t_end - config.time_offset
        n_inside = int(np.diff(np.searchsorted(fr.events.t, [t0, t1]))[0])
        entry: dict[str, Any] = {"frame": fr.index, "exposure_s": [fr.t_begin, fr.t_end],
                                 "events_in_exposure": n_inside}
        entries.append(entry)
        if n_inside == 0:
            entry["status"] = FrameStatus.TOO_FEW_EVENTS
        else:
            todo.append(len(entries) - 1)
    items = [(frames[i].events, frames[i].image, frames[i].t_begin, frames[i].t_end) for i in todo]
    if batched:
        results = deblur_batch(items, config=config, devices=devices, batch_size=batch_size,
                               min_length=min_length, column_offsets=column_offsets)
    else:
        results = [deblur(*item, config=config, min_length=min_length, column_offsets=column_offsets)
                   for item in items]
    images = [fr.image for fr in frames]
    for i, result in zip(todo, results):
        entry = entries[i]
        images[i], entry["status"] = result.image, result.status
        entry["timings_s"] = {k: float(v) for k, v in result.timings.items()}
        if result.status == FrameStatus.DEBLURRED and result.kernel is not None:  # the PSF deconvolved with
            entry["kernel_size"] = int(result.kernel.shape[0])
        if result.edge_agreement is not None:
            entry["edge_agreement"] = dict(result.edge_agreement)
        if result.uncertainty is not None:
            entry["kernel_uncertainty"] = result.uncertainty.to_report()
        if result.kernel_estimate is not None:
            est = result.kernel_estimate
            entry["velocities_px_per_s"] = est.velocities.tolist()
            entry["window_results"] = list(est.result_names)
            entry["motion_model"] = est.field.model if est.field is not None else "translation"
        if result.selection is not None:
            entry["motion_selection"] = result.selection.to_report()
    return [_Restored(e, im, fr) for e, im, fr in zip(entries, images, frames)]


def _fuse_stream(items, k: int, config: DeblurConfig, window: float):
    """Fuse the `k` restored neighbours on each side onto each frame of a stream of
    `_Restored` (`fusion.fuse_frame`); yields `(entry, image)` in order, holding `2 k + 1`
    frames. Each consecutive pair's motion is estimated once, from the earlier frame's events
    (its slice reaches past the next mid-exposure), into the cache `fuse_frame` reads."""
    from .fusion import fuse_frame, pair_motion

    buffer: list[_Restored] = []
    motions: dict = {}

    def mid(item: _Restored) -> float:
        return 0.5 * (item.frame.t_begin + item.frame.t_end) - config.time_offset

    def fused(c: int):
        res = fuse_frame(
            c, [b.image for b in buffer], [mid(b) for b in buffer], buffer[c].frame.events, k=k,
            config=config.kernel, window_duration=window, motions=motions,
            skip=[b.entry["status"] != FrameStatus.DEBLURRED for b in buffer],
            frame_scale=config.frame_scale, frame_offset=buffer[0].entry["frame"],
        )
        return buffer[c].entry | {"fusion": res.to_report()}, res.image

    for item in items:
        if buffer:
            prev = buffer[-1]
            pair_motion(prev.frame.events, mid(prev), mid(item), motions, config.kernel, window)
        buffer.append(item)
        if len(buffer) > k:
            yield fused(len(buffer) - 1 - k)
        if len(buffer) == 2 * k + 1:  # the oldest frame is no one's neighbour any more
            gone = buffer.pop(0)
            motions.pop((mid(gone), mid(buffer[0])), None)
    for c in range(max(len(buffer) - k, 0), len(buffer)):
        yield fused(c)
