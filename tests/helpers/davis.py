"""Stand-ins for the two still DAVIS346 recordings of `shared/data` (AEDAT4), for a clone that
does not have that folder: the same file names, sensor, event counts, frame counts, frame
periods, exposures and first event time, written through `jaxdeblur.write_recording`'s AEDAT4
writer. The camera is still and nothing moves, as in the real files: the events are background
activity (uniform over pixels and time, random polarity) and every frame is the same scene plus
read noise, so the tests' still-camera checks (a kernel near a delta or no measurable motion, the
output equal to the input within noise) hold for the stand-ins as for the real recordings.
"""

import pathlib
from typing import NamedTuple

import numpy as np

SENSOR = (346, 260)


class StillRecording(NamedTuple):
    """What a still DAVIS346 recording holds (times in microseconds, as AEDAT4 stores them)."""

    name: str
    n_events: int
    duration_us: int
    n_frames: int
    first_exposure_us: int  # after the first event
    period_us: int
    exposure_us: int
    t0_us: int  # the first event's time


#: The two recordings' figures (shared/data/README.md; tests/test_io.py checks the same).
RECORDINGS = (
    StillRecording("davis346_traffic_static.aedat4", 78_830, 2_360_000, 59, 10_000, 40_000, 500,
                   1_600_000_000_000_000),
    StillRecording("davis346_lab_static.aedat4", 117_667, 130_000, 3, 20_000, 40_000, 4_773,
                   1_633_953_690_975_950),
)


def _scene() -> np.ndarray:
    """`[260, 346]` uint8: scikit-image's camera, resized to the sensor."""
    import skimage.data
    import skimage.transform

    img = skimage.transform.resize(skimage.data.camera(), SENSOR[::-1], anti_aliasing=True)
    return np.round(255 * img).astype(np.uint8)


def write_still_recording(path: pathlib.Path, rec: StillRecording, seed: int) -> None:
    """One stand-in recording at `path` (seeded)."""
    import jaxdeblur as jd

    rng = np.random.default_rng(seed)
    t_us = np.sort(rng.integers(0, rec.duration_us, rec.n_events))
    t_us[0] = 0
    x = rng.integers(0, SENSOR[0], rec.n_events)
    y = rng.integers(0, SENSOR[1], rec.n_events)
    p = rng.choice(np.array([-1, 1]), rec.n_events)
    events = jd.Events(x, y, (rec.t0_us + t_us) / 1e6, p, SENSOR)
    begin_us = rec.t0_us + rec.first_exposure_us + rec.period_us * np.arange(rec.n_frames)
    scene = _scene().astype(np.float64)
    frames = np.clip(np.round(scene + rng.normal(0.0, 2.0, (rec.n_frames, *scene.shape))), 0, 255)
    jd.write_recording(path, events, frames.astype(np.uint8), begin_us / 1e6,
                       (begin_us + rec.exposure_us) / 1e6)


def write_stand_ins(folder: pathlib.Path) -> pathlib.Path:
    """Both stand-ins in `folder`; returns it."""
    for k, rec in enumerate(RECORDINGS):
        write_still_recording(folder / rec.name, rec, seed=k)
    return folder
