"""Scenes shared by several test files, simulated once per test process.

Files that build the same scene also build the same compiled programs, which the test run's
compilation cache (tests/conftest.py) then compiles once between them.
"""

import functools
import pathlib

import numpy as np

import jaxdeblur


@functools.cache
def moving_sequence() -> jaxdeblur.SimulatedSequence:
    """A camera moving on a circle: 3 exposures of 40 ms, 10 ms apart, 160x120, 20 px of blur
    per exposure, about 0.78 M events; `t_begin` keeps every event time >= 0 (AEDAT4 needs it)."""
    return jaxdeblur.simulate_sequence("camera", "circle", n_frames=3, sensor_size=(160, 120),
                                       blur_length=20.0, t_begin=0.1, seed=1)


def write_moving_recording(path: pathlib.Path) -> pathlib.Path:
    """`moving_sequence()` written to `path` (its format from the suffix), frames and events."""
    seq = moving_sequence()
    jaxdeblur.write_recording(path, seq.events, np.stack([f.blurred for f in seq.frames]),
                              [f.t_begin for f in seq.frames], [f.t_end for f in seq.frames])
    return path
