"""Camera intrinsics from a DV calibration file (`--calibration FILE`, `read_calibration`).

DV's calibration tools write the camera's pinhole intrinsics (focal lengths, principal point,
the resolution they were measured at) and its lens distortion. dv-processing reads them (its
`CalibrationSet`, both its JSON format and DV's XML); this module picks the camera, checks it
and hands its intrinsics to the rotation model. The distortion is not used: the rotation model
is a pinhole (docs/algorithms.md#motion-models).
"""

import dataclasses
import math
import pathlib

from ._errors import InputError, NotAvailableError

DV_INSTALL = "pip install 'jaxdeblur[dv]' (or pip install dv-processing)"


@dataclasses.dataclass(frozen=True)
class CameraCalibration:
    """One camera of a DV calibration file. It iterates as `(fx, fy, cx, cy)`, so it goes
    wherever intrinsics do (`DeblurConfig(intrinsics=...)`); the rotation model then also
    checks that the events come from a sensor of `resolution`.

    Attributes:
        fx, fy: focal lengths, px.
        cx, cy: principal point, px (pixel centres at integers, as the events' coordinates).
        resolution: `(width, height)` px of the sensor the calibration was made for.
        camera: the camera's name in the file.
        path: the file it was read from.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    resolution: tuple[int, int]
    camera: str
    path: str

    def __iter__(self):
        return iter((self.fx, self.fy, self.cx, self.cy))

    def __len__(self) -> int:
        return 4

    def check_sensor(self, sensor_size: tuple[int, int]) -> None:
        """`InputError` unless the events' `(width, height)` sensor is the calibrated one."""
        if tuple(sensor_size) != self.resolution:
            w, h = self.resolution
            raise InputError(
                f"{self.path}: camera {self.camera!r} is calibrated for a {w}x{h} sensor, the events "
                f"are from a {sensor_size[0]}x{sensor_size[1]} one"
            )


def read_calibration(path, camera: str | None = None) -> CameraCalibration:
    """The intrinsics of one camera of a DV calibration file (`.json` of dv-processing or DV's
    `.xml`; needs dv-processing).

    Arguments:
        path: the calibration file.
        camera: the camera's name in the file; `None` takes the only camera, or the master
            camera of a stereo rig.

    Raises:
        InputError: a missing or unreadable file, no such camera, a rig without a master,
            or intrinsics that are not finite and positive; the message names the file.
        NotAvailableError: dv-processing is not installed.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such calibration file")
    try:
        import dv_processing as dv
    except ImportError:
        raise NotAvailableError(f"reading a DV calibration file needs dv-processing: {DV_INSTALL}") from None
    try:
        cameras = dv.camera.CalibrationSet.LoadFromFile(str(path)).getCameraCalibrations()
    except Exception as e:  # dv-processing raises RuntimeError with a C++ stack trace
        text = str(e).split("Stacktrace:")[0].strip()
        reason = text.splitlines()[-1].removeprefix("RuntimeError: ") if text else type(e).__name__
        raise InputError(f"{path}: not a DV calibration file ({reason})") from None
    cals = list(cameras.values())
    if camera is not None:
        cals = [c for c in cals if c.name == camera]
        if not cals:
            names = ", ".join(repr(c.name) for c in cameras.values()) or "none"
            raise InputError(f"{path}: no camera named {camera!r} (cameras: {names})")
    elif len(cals) > 1:
        cals = [c for c in cals if c.master]
        if len(cals) != 1:
            raise InputError(f"{path}: {len(cameras)} cameras and no single master; name one")
    if not cals:
        raise InputError(f"{path}: holds no camera calibration")
    cal = cals[0]
    (fx, fy), (cx, cy) = cal.focalLength, cal.principalPoint
    values = tuple(float(v) for v in (fx, fy, cx, cy))
    if not all(math.isfinite(v) for v in values) or min(values[:2]) <= 0:
        raise InputError(f"{path}: camera {cal.name!r} has unusable intrinsics {values}")
    w, h = cal.resolution
    return CameraCalibration(*values, resolution=(int(w), int(h)), camera=str(cal.name), path=str(path))
