"""Small checks and readers shared by several test files (not part of the package)."""

import csv

import numpy as np

from jaxdeblur import Events


def events_equal(a: Events, b: Events, *, sensor_size: bool = True) -> bool:
    """Whether two event sets are identical: every `x`, `y`, `t`, `p` value, and the sensor size
    unless `sensor_size=False`; `same_events` asserts it field by field."""
    return ((not sensor_size or a.sensor_size == b.sensor_size)
            and all(np.array_equal(getattr(a, k), getattr(b, k)) for k in "xytp"))


def same_events(a: Events, b: Events) -> None:
    """Assert two event sets are identical: sensor size and every `x`, `y`, `t`, `p` value."""
    assert a.sensor_size == b.sensor_size
    for name in ("x", "y", "t", "p"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def psnr64(a, b) -> float:
    """PSNR in dB of `a` against `b` for images in `[0, 1]`, computed in float64."""
    return 10.0 * np.log10(1.0 / np.mean((np.asarray(a, np.float64) - b) ** 2))


def read_rows(path) -> list[dict]:
    """The rows of a CSV file with a header, as dicts of strings."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))
