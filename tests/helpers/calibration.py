"""DV calibration files for the tests, written by dv-processing itself."""

import numpy as np


def write_dv_calibration(path, intrinsics, resolution, cameras=("DAVIS346_0",), master=0):
    """A DV calibration file written by dv-processing itself, one pinhole camera per name."""
    import dv_processing as dv

    fx, fy, cx, cy = intrinsics
    calibrations = dv.camera.CalibrationSet()
    for i, name in enumerate(cameras):
        calibrations.addCameraCalibration(dv.camera.calibrations.CameraCalibration(
            name, "left" if i == 0 else "right", i == master, tuple(resolution), (cx + i, cy), (fx + i, fy),
            [0.0] * 5, dv.camera.DistortionModel.RADIAL_TANGENTIAL,
            dv.kinematics.Transformationf(0, np.eye(4, dtype=np.float32)), None))
    calibrations.writeToFile(str(path))
