"""Which motion model a frame gets: `--motion translation|rotation|affine|auto`.

`motion_model(name, sensor_size, intrinsics)` builds the model a name stands for (a rotation
needs the camera's intrinsics; without them it assumes `DEFAULT_FOV_DEG` and warns).
`estimate_with_motion` runs the estimator with that model, or, for `"auto"`, with translation
and with rotation and keeps the rotation only when the evidence says the blur varies over the
frame (`select`: docs/algorithms.md#model-selection). A frame that moves as one keeps the
translation's estimate, unchanged.
"""

import dataclasses
import warnings

import numpy as np

from ._calibration import CameraCalibration
from ._config import KernelConfig
from ._errors import InputError
from ._events import Events
from . import _estimate
from ._estimate import KernelEstimate
from ._motion import AbstractMotionModel, Affine, Rotation, Translation
from ._simulate_rotation import DEFAULT_FOV_DEG, default_intrinsics

MOTIONS = ("translation", "rotation", "affine", "auto")

#: `auto` keeps the rotation when its windows' contrast beats the translation's (median over
#: the windows of the ratio of their objectives, both on the same canvas and events) by this
#: factor: the two models are not nested (a rotation's pan is not uniform over the frame), so on
#: a translating camera the rotation's contrast is lower, and on a turning one higher
#: (docs/calibration.md#min_contrast_ratio)...
MIN_CONTRAST_RATIO = 1.0
#: ...and its kernel field varies: some region's path leaves the centre's by this many px rms.
MIN_FIELD_SPREAD = 0.5


def motion_model(name: str, sensor_size: tuple[int, int], intrinsics=None) -> AbstractMotionModel:
    """The motion model `name` (`MOTIONS` less `"auto"`) for a `(width, height)` sensor.

    Arguments:
        intrinsics: `(fx, fy, cx, cy)` px for `"rotation"` (or a `CameraCalibration`, whose
            resolution must be `sensor_size`); `None` assumes a horizontal field of
            view of `DEFAULT_FOV_DEG` degrees with the principal point at the centre (a
            warning says so). `"affine"` centres its field at `(cx, cy)` (the frame centre
            without intrinsics).
    """
    if name not in MOTIONS or name == "auto":
        raise InputError(f"unknown motion model {name!r}; choose one of {', '.join(MOTIONS)}")
    if name == "translation":
        return Translation()
    if intrinsics is None:
        if name == "rotation":
            warnings.warn(f"no camera intrinsics given: assuming a {DEFAULT_FOV_DEG:g} degree "
                          f"horizontal field of view (pass --intrinsics fx fy cx cy or --calibration FILE)", stacklevel=2)
        intrinsics = default_intrinsics(sensor_size)
    if isinstance(intrinsics, CameraCalibration):
        intrinsics.check_sensor(sensor_size)
    fx, fy, cx, cy = check_intrinsics(intrinsics)
    return Rotation(fx, fy, cx, cy) if name == "rotation" else Affine(cx, cy)


def check_intrinsics(intrinsics):
    """`(fx, fy, cx, cy)` as floats (a `CameraCalibration` as it is: it was checked when read);
    `InputError` unless four finite numbers with positive focal lengths."""
    if isinstance(intrinsics, CameraCalibration):
        return intrinsics
    try:
        values = tuple(float(v) for v in intrinsics)
    except (TypeError, ValueError):
        raise InputError(f"intrinsics must be four numbers fx fy cx cy, got {intrinsics!r}") from None
    if len(values) != 4 or not all(np.isfinite(values)) or min(values[:2]) <= 0:
        raise InputError(f"intrinsics must be fx fy cx cy with fx, fy > 0 px, got {intrinsics!r}")
    return values


@dataclasses.dataclass(frozen=True)
class Selection:
    """Why `auto` chose its model: the windows' median contrast ratio of rotation to
    translation, and the rotation's field spread (px rms of the furthest region's path from
    the centre's, `KernelField.spread`)."""

    chosen: str
    contrast_ratio: float
    field_spread: float

    def to_report(self) -> dict:
        return {"chosen": self.chosen, "contrast_ratio": float(self.contrast_ratio),
                "field_spread_px": float(self.field_spread),
                "rule": {"min_contrast_ratio": MIN_CONTRAST_RATIO, "min_field_spread_px": MIN_FIELD_SPREAD}}


def contrast_ratio(translation: KernelEstimate, rotation: KernelEstimate) -> float:
    """Median over the windows solved by both of the rotation's contrast over the
    translation's (their objectives are negative contrasts on the same canvas and events)."""
    ratio = rotation.objective / translation.objective
    ok = np.isfinite(ratio)
    return float(np.median(ratio[ok])) if ok.any() else 0.0


def select(translation: KernelEstimate, rotation: KernelEstimate) -> Selection:
    """The rule of `auto` (see the constants): rotation only with more contrast and a field
    that varies."""
    ratio = contrast_ratio(translation, rotation)
    spread = rotation.field.spread() if rotation.field is not None and rotation.motion else 0.0
    chosen = "rotation" if ratio > MIN_CONTRAST_RATIO and spread > MIN_FIELD_SPREAD else "translation"
    return Selection(chosen, ratio, spread)


def estimate_with_motion(
    events: Events, t_begin: float, t_end: float, *, config: KernelConfig, motion: str,
    intrinsics=None, min_length: int | None = None,
) -> tuple[KernelEstimate, Selection | None]:
    """`estimate_kernel` with the model `motion` names (`MOTIONS`; `"translation"` keeps
    `config.motion_model`), and `auto`'s `Selection` (None otherwise)."""
    if motion not in MOTIONS:
        raise InputError(f"unknown motion model {motion!r}; choose one of {', '.join(MOTIONS)}")

    def model_config(name):
        if name == "translation":
            return config
        return dataclasses.replace(config, motion_model=motion_model(name, events.sensor_size, intrinsics))

    if motion != "auto":
        return _estimate.estimate_kernel(events, t_begin, t_end, config=model_config(motion),
                                         min_length=min_length), None
    # Both models solve the same windows.
    exposure = _estimate.prepare_exposure(events, t_begin, t_end, config)
    translation = _estimate.estimate_exposure(exposure, config, min_length)
    rotation = _estimate.estimate_exposure(exposure, model_config("rotation"), min_length)
    selection = select(translation, rotation)
    return (rotation if selection.chosen == "rotation" else translation), selection
