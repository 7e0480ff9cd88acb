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

from ._config import KernelConfig
from ._errors import InputError
from ._events import Events
from ._estimate import KernelEstimate, estimate_kernel
from ._motion import AbstractMotionModel, Affine, Rotation, Translation
from ._simulate_rotation import DEFAULT_FOV_DEG, default_intrinsics

MOTIONS = ("translation", "rotation", "affine", "auto")

#: `auto` keeps the rotation when its windows' median contrast gain over zero motion exceeds
#: the translation's by this factor (`1 + gain`)...
MIN_CONTRAST_RATIO = 1.02
#: ...and its kernel field varies: some region's path leaves the centre's by this many px rms.
MIN_FIELD_SPREAD = 0.5


def motion_model(name: str, sensor_size: tuple[int, int], intrinsics=None) -> AbstractMotionModel:
    """The motion model `name` (`MOTIONS` less `"auto"`) for a `(width, height)` sensor.

    Arguments:
        intrinsics: `(fx, fy, cx, cy)` px for `"rotation"`; `None` assumes a horizontal field of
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
                          f"horizontal field of view (pass --intrinsics fx fy cx cy)", stacklevel=2)
        intrinsics = default_intrinsics(sensor_size)
    fx, fy, cx, cy = check_intrinsics(intrinsics)
    return Rotation(fx, fy, cx, cy) if name == "rotation" else Affine(cx, cy)


def check_intrinsics(intrinsics) -> tuple[float, float, float, float]:
    """`(fx, fy, cx, cy)` as floats; `InputError` unless four finite numbers with positive focal
    lengths."""
    try:
        values = tuple(float(v) for v in intrinsics)
    except (TypeError, ValueError):
        raise InputError(f"intrinsics must be four numbers fx fy cx cy, got {intrinsics!r}") from None
    if len(values) != 4 or not all(np.isfinite(values)) or min(values[:2]) <= 0:
        raise InputError(f"intrinsics must be fx fy cx cy with fx, fy > 0 px, got {intrinsics!r}")
    return values


@dataclasses.dataclass(frozen=True)
class Selection:
    """Why `auto` chose its model: each candidate's median window gain and the rotation's
    field spread (px rms of the furthest region's path from the centre's)."""

    chosen: str
    gains: dict[str, float]
    field_spread: float

    def to_report(self) -> dict:
        return {"chosen": self.chosen, "median_gain": dict(self.gains),
                "field_spread_px": float(self.field_spread),
                "rule": {"min_contrast_ratio": MIN_CONTRAST_RATIO, "min_field_spread_px": MIN_FIELD_SPREAD}}


def median_gain(estimate: KernelEstimate) -> float:
    """Median contrast gain over zero motion of the windows solved on their own."""
    own = np.isfinite(estimate.objective)
    return float(np.median(estimate.improvement[own])) if own.any() else 0.0


def select(translation: KernelEstimate, rotation: KernelEstimate) -> Selection:
    """The rule of `auto` (see the constants): rotation only with clearly more contrast and a
    field that varies."""
    gains = {"translation": median_gain(translation), "rotation": median_gain(rotation)}
    spread = rotation.field.spread() if rotation.field is not None else 0.0
    better = (1.0 + gains["rotation"]) > MIN_CONTRAST_RATIO * (1.0 + gains["translation"])
    chosen = "rotation" if rotation.motion and better and spread > MIN_FIELD_SPREAD else "translation"
    return Selection(chosen, gains, spread)


def estimate_with_motion(
    events: Events, t_begin: float, t_end: float, *, config: KernelConfig, motion: str,
    intrinsics=None, min_length: int | None = None,
) -> tuple[KernelEstimate, Selection | None]:
    """`estimate_kernel` with the model `motion` names (`MOTIONS`; `"translation"` keeps
    `config.motion_model`), and `auto`'s `Selection` (None otherwise)."""
    if motion not in MOTIONS:
        raise InputError(f"unknown motion model {motion!r}; choose one of {', '.join(MOTIONS)}")

    def run(name):
        cfg = config
        if name != "translation":
            cfg = dataclasses.replace(config, motion_model=motion_model(name, events.sensor_size, intrinsics))
        return estimate_kernel(events, t_begin, t_end, config=cfg, min_length=min_length)

    if motion != "auto":
        return run(motion), None
    translation = run("translation")
    rotation = run("rotation")
    selection = select(translation, rotation)
    return (rotation if selection.chosen == "rotation" else translation), selection
