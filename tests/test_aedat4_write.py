"""Writing AEDAT4 recordings (dv-processing) and reading them back (`aedat`): the round trip,
the rules of the format, and a moving simulated recording deblurred through the CLI."""

import inspect
import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

import jaxdeblur
from jaxdeblur import (
    Aedat4RecordingWriter,
    Events,
    InputError,
    NotAvailableError,
    RecordingWriter,
    open_recording,
    read_image,
    read_recording,
    write_recording,
)
from helpers.scenes import moving_sequence, write_moving_recording

SENSOR = (20, 15)


def _events(n=3000, seed=0, grid=True):
    """Sorted random events over 0.1 s; times on the 1 us grid (`k / 1e6`) unless `grid` is False."""
    rng = np.random.default_rng(seed)
    t_us = np.sort(rng.integers(0, 100_000, n))
    t = t_us / 1e6 if grid else t_us / 1e6 + rng.uniform(-0.49e-6, 0.49e-6, n)
    t = np.maximum(t, 0.0)
    return Events(rng.integers(0, SENSOR[0], n), rng.integers(0, SENSOR[1], n), np.sort(t),
                  rng.choice([-1, 1], n), SENSOR)


def _files(directory):
    return sorted(p.name for p in pathlib.Path(directory).iterdir())


@pytest.mark.parametrize("colour", [False, True])
def test_round_trip_is_exact(tmp_path, colour):
    """Events (t to 1 us, x, y, polarity), uint8 pixels and exposures read back exactly; frames
    given out of order come back sorted by exposure begin, timestamps equal to the begin."""
    ev = _events()
    rng = np.random.default_rng(1)
    shape = (4, SENSOR[1], SENSOR[0]) + ((3,) if colour else ())
    images = rng.integers(0, 256, shape, dtype=np.uint8)
    if colour:  # channel order: a pure-red frame must come back red
        images[0] = 0
        images[0, ..., 0] = 255
    begin = np.array([50_000, 10_000, 30_000, 20_000]) / 1e6  # s on the us grid, out of order on purpose
    end = np.array([57_000, 14_100, 35_000, 26_000]) / 1e6
    path = tmp_path / "rec.aedat4"
    write_recording(path, ev, images, begin, end)
    assert _files(tmp_path) == ["rec.aedat4"]  # no temporary file left

    order = np.argsort(begin)
    want_images = images[order].astype(np.float32) / np.float32(255)
    with open_recording(path) as rec:
        assert rec.format == "aedat4"
        assert rec.sensor_size == SENSOR
        assert rec.frame_shape == shape[1:]
        assert rec.n_events == len(ev)
        assert rec.event_time_range == (ev.t[0], ev.t[-1])
        np.testing.assert_array_equal(rec.exposures, np.stack([begin[order], end[order]], 1))
        np.testing.assert_array_equal(rec.timestamps, begin[order])
        frames = list(rec.iter_frames())
        for i, fr in enumerate(frames):
            assert (fr.t_begin, fr.t_end) == (begin[order][i], end[order][i])
            np.testing.assert_array_equal(fr.image, want_images[i])
            want = ev.time_slice(fr.t_begin, fr.t_end)
            assert len(want) > 50
            for name in "xytp":
                np.testing.assert_array_equal(getattr(fr.events, name), getattr(want, name))
        whole = rec.events_between(0.0, 1.0)
    for name in "xytp":
        np.testing.assert_array_equal(getattr(whole, name), getattr(ev, name))
    if colour:
        np.testing.assert_array_equal(frames[np.argsort(order)[0]].image[0, 0], [1.0, 0.0, 0.0])

    events, fr = read_recording(path)
    np.testing.assert_array_equal(events.t, ev.t)
    np.testing.assert_array_equal(fr.images, want_images)
    np.testing.assert_array_equal(fr.exposure_begin, begin[order])
    np.testing.assert_array_equal(fr.exposure_end, end[order])


def test_times_round_to_the_microsecond_and_floats_to_8_bits(tmp_path):
    """Off-grid times move to the nearest us (at most 0.5 us); float pixels to the nearest
    k / 255, and float pixels that are k / 255 already read back bit-exact."""
    ev = _events(grid=False)
    rng = np.random.default_rng(2)
    images = rng.random((2, SENSOR[1], SENSOR[0])).astype(np.float32)
    on_grid = (rng.integers(0, 256, (SENSOR[1], SENSOR[0])).astype(np.float32) / np.float32(255))
    images[1] = on_grid
    begin, end = np.array([0.0100004, 0.0300006]), np.array([0.0170004, 0.0370006])
    path = tmp_path / "rec.aedat4"
    write_recording(path, ev, images, begin, end)
    events, fr = read_recording(path)
    np.testing.assert_array_equal(events.t, np.round(ev.t * 1e6) / 1e6)
    assert np.max(np.abs(events.t - ev.t)) <= 0.5e-6
    np.testing.assert_array_equal(fr.exposure_begin, [0.01, 0.030001])
    np.testing.assert_array_equal(fr.exposure_end, [0.017, 0.037001])
    np.testing.assert_array_equal(fr.images[0], np.round(images[0] * 255).astype(np.float32) / np.float32(255))
    assert np.max(np.abs(fr.images[0] - images[0])) <= 0.5 / 255 + 1e-7
    np.testing.assert_array_equal(fr.images[1], on_grid)


def test_recording_writer_streams_aedat4(tmp_path):
    """`RecordingWriter(*.aedat4)` is an `Aedat4RecordingWriter`: packets and frames added in
    turn read back as `write_recording` of the whole; HDF5 paths keep the HDF5 writer."""
    ev = _events()
    images = np.random.default_rng(3).integers(0, 256, (3, 10, 12), dtype=np.uint8)
    begin = np.array([10_000, 40_000, 70_000]) / 1e6
    end = np.array([30_000, 60_000, 90_000]) / 1e6
    path = tmp_path / "streamed.aedat4"
    with RecordingWriter(path, SENSOR, frame_size=(12, 10), compression="zstd") as w:
        assert type(w) is Aedat4RecordingWriter
        for k in range(3):
            w.add_events(ev.time_slice(begin[k] - 0.01, end[k]))
            w.add_frame(images[k], begin[k], end[k], timestamp=begin[k])
        w.add_events(ev.time_slice(end[2], 1.0))
        assert not path.exists()  # appears only when the block exits
    assert (w.n_events, w.n_frames) == (len(ev), 3)
    events, fr = read_recording(path)
    np.testing.assert_array_equal(events.t, ev.t)
    np.testing.assert_array_equal(events.x, ev.x)
    np.testing.assert_array_equal(fr.images, images.astype(np.float32) / np.float32(255))
    np.testing.assert_array_equal(fr.timestamps, begin)
    assert type(RecordingWriter(tmp_path / "r.h5", SENSOR)) is RecordingWriter
    # the dispatching __new__ hides neither signature
    assert list(inspect.signature(RecordingWriter).parameters) == ["path", "sensor_size", "t_offset", "compression"]
    assert list(inspect.signature(Aedat4RecordingWriter).parameters) == [
        "path", "sensor_size", "frame_size", "t_offset", "compression"]


def test_aedat4_rules_are_refused_in_one_line(tmp_path):
    ev = _events()
    img = np.zeros((2, SENSOR[1], SENSOR[0]), np.uint8)
    path = tmp_path / "rec.aedat4"
    cases = [
        (dict(events=Events(ev.x, ev.y, ev.t - 0.001, ev.p, SENSOR)), "unsigned microseconds"),
        (dict(images=img.astype(np.uint16)), "8-bit"),
        (dict(timestamps=[0.015, 0.035]), "exposure begin as timestamp"),
        (dict(compression="gzip"), "unknown AEDAT4 compression"),
        (dict(exposure_end=[0.0100004, 0.04]), "under 1 us"),
    ]
    for change, message in cases:
        kw = dict(events=ev, images=img, exposure_begin=[0.01, 0.03], exposure_end=[0.02, 0.04]) | change
        with pytest.raises(InputError, match=message) as err:
            write_recording(path, **kw)
        assert "\n" not in str(err.value)
        assert _files(tmp_path) == []  # nothing written, no temporary file left
    with pytest.raises(InputError, match="absolute times"):
        RecordingWriter(path, SENSOR, t_offset=0)
    with pytest.raises(InputError, match=r"pass frame_size=\(30, 20\)"):
        with RecordingWriter(path, SENSOR) as w:
            w.add_frame(np.zeros((20, 30), np.uint8), 0.01, 0.02)
    path.write_bytes(b"previous")
    with pytest.raises(InputError, match="order of exposure begin"):
        with RecordingWriter(path, SENSOR) as w:
            w.add_events(ev)
            w.add_frame(img[0], 0.03, 0.04)
            w.add_frame(img[1], 0.01, 0.02)
    with pytest.raises(InputError, match="in time order"):
        with RecordingWriter(path, SENSOR) as w:
            w.add_events(ev.time_slice(0.05, 1.0))
            w.add_events(ev.time_slice(0.0, 0.05))
    with pytest.raises(InputError, match="no frames were added"):
        with RecordingWriter(path, SENSOR) as w:
            w.add_events(ev)
    assert path.read_bytes() == b"previous"  # a failed write leaves the target as it was
    assert _files(tmp_path) == ["rec.aedat4"]


def test_without_dv_processing_writing_aedat4_says_what_to_install(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "dv_processing", None)  # makes `import dv_processing` fail
    ev = _events()
    img = np.zeros((1, SENSOR[1], SENSOR[0]), np.uint8)
    with pytest.raises(NotAvailableError, match=r"^writing \.aedat4 needs dv-processing: pip install 'jaxdeblur\[aedat4-write\]'") as err:
        write_recording(tmp_path / "rec.aedat4", ev, img, [0.01], [0.02])
    assert "\n" not in str(err.value)
    with pytest.raises(NotAvailableError, match="aedat4-write"):
        RecordingWriter(tmp_path / "rec.aedat4", SENSOR)
    assert _files(tmp_path) == []
    write_recording(tmp_path / "rec.h5", ev, img, [0.01], [0.02])  # HDF5 needs no dv-processing
    np.testing.assert_array_equal(read_recording(tmp_path / "rec.h5")[0].t, ev.t)


# ------------------------------------------------------------------------------------------
# A moving simulated recording in AEDAT4, deblurred through the command line

# PSNR (dB) against the sharp reference, measured on `moving_sequence()` (frames 0, 1, 2):
#   blurred input (8-bit, as stored)   19.47  19.15  18.67
#   deblurred, --fuse 0                32.53  32.69  37.93   (gain 13.06 13.54 19.26)
#   deblurred, --fuse 1                33.05  35.06  37.56   (gain 13.58 15.91 18.89; all four
#                                      neighbours used)
# The asserted gain is half the measured one, per frame.
MIN_GAIN_DB = (6.5, 6.7, 9.4)


@pytest.fixture(scope="module")
def moving_aedat4(tmp_path_factory):
    """The shared moving scene (tests/helpers/scenes.py) written as AEDAT4, and its truth."""
    path = write_moving_recording(tmp_path_factory.mktemp("aedat4") / "moving.aedat4")
    return moving_sequence(), path


@pytest.mark.slow
@pytest.mark.parametrize("fuse", [0, 1])
def test_cli_deblurs_a_moving_aedat4_recording(moving_aedat4, tmp_path, fuse):
    seq, path = moving_aedat4
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "jaxdeblur.cli", "deblur", "--recording", str(path), "--out-dir", str(out)]
    run = subprocess.run(cmd + ["--fuse", str(fuse)], capture_output=True, text=True, timeout=900,
                         env=os.environ | {"PYTHONPATH": str(pathlib.Path(jaxdeblur.__file__).parent.parent)})
    assert run.returncode == 0, run.stderr[-2000:]
    assert "3 frames written" in run.stdout and "3 deblurred" in run.stdout
    report = json.loads((out / "report.json").read_text())
    assert report["fuse"] == fuse
    assert [e["status"] for e in report["frames"]] == ["deblurred"] * 3
    used = 0
    for i, (entry, frame) in enumerate(zip(report["frames"], seq.frames)):
        assert entry["frame"] == i
        assert entry["exposure_s"] == [round(frame.t_begin, 6), round(frame.t_end, 6)]
        restored, _ = read_image(out / entry["output"])
        blurred = np.round(frame.blurred * 255) / 255  # the input as stored (8 bits)
        gain = jaxdeblur.psnr(restored, frame.sharp) - jaxdeblur.psnr(blurred, frame.sharp)
        assert gain > MIN_GAIN_DB[i], (i, gain)
        if fuse:
            fusion = entry["fusion"]
            assert fusion["neighbour_frames"] == [j for j in (i - 1, i + 1) if 0 <= j < 3]
            assert len(fusion["neighbours"]) == len(fusion["neighbour_frames"])
            assert all(isinstance(n["used"], bool) and n["reason"] for n in fusion["neighbours"])
            used += sum(n["used"] for n in fusion["neighbours"])
        else:
            assert "fusion" not in entry
    assert used >= 3 or not fuse  # measured: all 4 neighbours pass the fusion checks
