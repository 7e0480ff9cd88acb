"""Event, frame and image I/O: real recordings, round trips, and every bad input's message."""

import inspect
import os
import re

import aedat
import cv2
import h5py
import numpy as np
import pytest

import jaxdeblur
from jaxdeblur import Events, InputError, UnsortedEventsWarning
from jaxdeblur import _files
from jaxdeblur import io as jio
from helpers.checks import same_events

LAB = "davis346_lab_static.aedat4"
TRAFFIC = "davis346_traffic_static.aedat4"


# ------------------------------------------------------------------------------------------
# Fixtures


@pytest.fixture(scope="module")
def synthetic() -> Events:
    """5000 sorted events on a 1 us grid at an absolute (Unix-like) clock, 64x48 sensor."""
    rng = np.random.default_rng(0)
    n = 5000
    t_us = 1_600_000_000_000_000 + np.sort(rng.integers(0, 2_000_000, n))
    return Events(
        rng.integers(0, 64, n), rng.integers(0, 48, n), t_us / 1e6, rng.integers(0, 2, n), (64, 48)
    )


@pytest.fixture(scope="module")
def lab(shared_data):
    return jio.read_recording(shared_data / LAB)


@pytest.fixture(scope="module")
def traffic(shared_data):
    return jio.read_recording(shared_data / TRAFFIC)


def _aedat_reference(path):
    """Events and frames straight from the decoder, for comparison."""
    evs, frames = [], []
    for packet in aedat.Decoder(str(path)):
        if "events" in packet:
            evs.append(packet["events"])
        elif "frame" in packet:
            frames.append(packet["frame"])
    return np.concatenate(evs), frames


def _write_dsec(path, x, y, t_rel_us, p, t_offset=None, **attrs):
    with h5py.File(path, "w") as f:
        g = f.create_group("events")
        g["x"], g["y"], g["t"], g["p"] = x, y, t_rel_us, p
        if t_offset is not None:
            f["t_offset"] = np.int64(t_offset)
        f.attrs.update(attrs)


# ------------------------------------------------------------------------------------------
# Real DAVIS346 recordings


@pytest.mark.parametrize(
    "name, n_events, n_frames, exposure_us", [(TRAFFIC, 78_830, 59, 500), (LAB, 117_667, 3, 4773)]
)
def test_real_recording(shared_data, name, n_events, n_frames, exposure_us):
    events, frames = jio.read_recording(shared_data / name)
    assert len(events) == n_events
    assert events.sensor_size == (346, 260)
    assert np.all(np.diff(events.t) >= 0)
    assert len(frames) == n_frames and frames.sensor_size == (346, 260)
    assert frames.images.shape == (n_frames, 260, 346) and frames.images.dtype == np.float32
    assert 0.0 <= frames.images.min() and frames.images.max() <= 1.0
    duration_us = (frames.exposure_end - frames.exposure_begin) * 1e6
    # float64 seconds at ~1.6e9 s resolve 0.24 us: the microsecond values must survive.
    np.testing.assert_array_equal(np.round(duration_us), exposure_us)
    assert np.all(np.abs(duration_us - exposure_us) < 0.5)
    assert np.all(frames.exposure_begin < frames.exposure_end)
    assert np.all(np.diff(frames.exposure_begin) > 0) and np.all(np.diff(frames.timestamps) > 0)
    # Frames and events share one clock (seconds, same epoch): the spans overlap.
    assert frames.exposure_begin[0] < events.t[-1] and events.t[0] < frames.exposure_end[-1]
    assert abs(frames.exposure_begin[0] - events.t[0]) < 0.1


def test_lab_matches_decoder(shared_data, lab):
    events, frames = lab
    raw, raw_frames = _aedat_reference(shared_data / LAB)
    assert events.t[0] == 1633953690.975950
    np.testing.assert_array_equal(events.t, raw["t"] / 1e6)
    np.testing.assert_array_equal(events.x, raw["x"])
    np.testing.assert_array_equal(events.y, raw["y"])
    np.testing.assert_array_equal(events.p, np.where(raw["on"], 1, -1))
    np.testing.assert_array_equal(frames.images[1], raw_frames[1]["pixels"] / np.float32(255))
    assert frames.exposure_begin[0] == raw_frames[0]["exposure_begin_t"] / 1e6
    assert frames.timestamps[2] == raw_frames[2]["t"] / 1e6


def test_read_events_and_frames_agree_with_recording(shared_data, traffic):
    events, frames = traffic
    same_events(jio.read_events(shared_data / TRAFFIC), events)
    alone = jio.read_frames(shared_data / TRAFFIC)
    np.testing.assert_array_equal(alone.images, frames.images)
    np.testing.assert_array_equal(alone.exposure_end, frames.exposure_end)


def test_aedat_t_range_and_units(shared_data, lab):
    events, frames = lab
    t0, t1 = frames.exposure_begin[1], frames.exposure_end[1]
    sliced = jio.read_events(shared_data / LAB, t_range=(t0, t1))
    same_events(sliced, events.time_slice(t0, t1))
    assert 0 < len(sliced) < len(events)
    # time_unit overrides the stored unit: reading us as ms scales t by 1000.
    as_ms = jio.read_events(shared_data / LAB, time_unit="ms")
    np.testing.assert_allclose(as_ms.t, events.t * 1e3, rtol=1e-15)
    assert jio.stored_time_unit(shared_data / LAB) == "us"


# ------------------------------------------------------------------------------------------
# Round trips


@pytest.mark.parametrize("ext", [".txt", ".csv", ".npz", ".h5", ".hdf5"])
def test_round_trip(tmp_path, synthetic, ext):
    path = tmp_path / f"ev{ext}"
    jio.write_events(path, synthetic)
    back = jio.read_events(path)
    same_events(back, synthetic)
    assert back.t.dtype == np.float64 and back.p.dtype == np.int8
    assert [q.name for q in tmp_path.iterdir()] == [path.name]  # no temp file left over


def test_round_trip_real_recording_via_hdf5(tmp_path, lab):
    events, _ = lab
    jio.write_events(tmp_path / "lab.h5", events)
    same_events(jio.read_events(tmp_path / "lab.h5"), events)
    with h5py.File(tmp_path / "lab.h5") as f:  # DSEC layout as documented
        assert f["events/t"].dtype == np.int64 and f["events/x"].dtype == np.uint16
        assert f["events/t"][0] == 0 and f["t_offset"][()] == 1633953690975950
        np.testing.assert_array_equal(np.unique(f["events/p"][:]), [0, 1])
        ms = f["ms_to_idx"][:]
        t = f["events/t"][:]
        np.testing.assert_array_equal(ms, np.searchsorted(t, 1000 * np.arange(len(ms))))


def test_format_override(tmp_path, synthetic):
    path = tmp_path / "events.bin"
    jio.write_events(path, synthetic, format="hdf5")
    assert h5py.is_hdf5(path)
    same_events(jio.read_events(path, format="h5"), synthetic)
    assert jio.stored_time_unit(path, format=".hdf5") == "us"


def test_written_file_mode_follows_umask(tmp_path, synthetic):
    old = os.umask(0o022)
    try:
        jio.write_events(tmp_path / "ev.npz", synthetic)
    finally:
        os.umask(old)
    assert (tmp_path / "ev.npz").stat().st_mode & 0o777 == 0o644


# ------------------------------------------------------------------------------------------
# Text reader


def test_text_layout_variants(tmp_path):
    text = (
        "# Event Camera Dataset\n# sensor_size 10 8\n"
        "0.5 1 2 1\r\n"
        "\n"
        "0.75  3 4 0  \n"
        "   1.0\t5 6 1 # trailing comment\n"
        "1e0 9 7 0"  # no final newline
    )
    (tmp_path / "ev.txt").write_text(text)
    ev = jio.read_events(tmp_path / "ev.txt")
    np.testing.assert_array_equal(ev.t, [0.5, 0.75, 1.0, 1.0])
    np.testing.assert_array_equal(ev.x, [1, 3, 5, 9])
    np.testing.assert_array_equal(ev.y, [2, 4, 6, 7])
    np.testing.assert_array_equal(ev.p, [1, -1, 1, -1])
    assert ev.sensor_size == (10, 8)
    # Comma separated (by the first data line), spaces around fields allowed.
    (tmp_path / "ev.csv").write_text("# t,x,y,p\n0.5, 1, 2, 1\n0.75,3,4,0\n")
    ev = jio.read_events(tmp_path / "ev.csv")
    np.testing.assert_array_equal(ev.t, [0.5, 0.75])
    np.testing.assert_array_equal(ev.p, [1, -1])
    (tmp_path / "mixed.csv").write_text("0.5,1,2,1\n0.75 3 4 0\n")
    with pytest.raises(InputError, match=r"mixed\.csv: line 2: expected 4 columns 't x y p', found 1$"):
        jio.read_events(tmp_path / "mixed.csv")
    # Without the header the sensor is inferred as max + 1; sensor_size= overrides.
    (tmp_path / "plain.txt").write_text("0.5 1 2 1\n0.6 9 7 0\n")
    assert jio.read_events(tmp_path / "plain.txt").sensor_size == (10, 8)
    assert jio.read_events(tmp_path / "plain.txt", sensor_size=(20, 30)).sensor_size == (20, 30)
    assert jio.stored_time_unit(tmp_path / "plain.txt") == "s"
    np.testing.assert_array_equal(jio.read_events(tmp_path / "plain.txt", time_unit="ms").t, [5e-4, 6e-4])


def test_text_blocks_match_loadtxt(tmp_path, monkeypatch):
    rng = np.random.default_rng(1)
    n = 3000
    rows = np.column_stack(
        [np.sort(rng.uniform(0, 5, n)), rng.integers(0, 240, n), rng.integers(0, 180, n), rng.integers(0, 2, n)]
    )
    path = tmp_path / "ev.txt"
    np.savetxt(path, rows, fmt=["%.9f", "%d", "%d", "%d"], header="t x y p")
    monkeypatch.setattr(jio, "TEXT_LINES", 64)  # many blocks
    ev = jio.read_events(path)
    ref = np.loadtxt(path)
    np.testing.assert_array_equal(ev.t, ref[:, 0])
    np.testing.assert_array_equal(ev.x, ref[:, 1])
    np.testing.assert_array_equal(ev.y, ref[:, 2])
    np.testing.assert_array_equal(ev.p, np.where(ref[:, 3] > 0, 1, -1))
    # An error deep in the file is reported with its absolute line number.
    lines = path.read_text().splitlines()
    lines[2500] = "1.0 2 3"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=rf"^{re.escape(str(path))}: line 2501: expected 4 columns 't x y p', found 3$"):
        jio.read_events(path)


@pytest.mark.parametrize(
    "line, message",
    [
        ("0.2 1 2", "line 2: expected 4 columns 't x y p', found 3"),
        ("0.2 1 2 1 5", "line 2: expected 4 columns 't x y p', found 5"),
        ("0.2 1 abc 1", "line 2: cannot read 'abc' as a number"),
        ("0.2 nan 2 1", "line 2: x is NaN or inf"),
        ("inf 1 2 1", "line 2: t is NaN or inf"),
        ("0.2 1.5 2 1", "line 2: x and y must be whole pixel coordinates"),
        ("0.2 1 2 2", "line 2: polarity must be 0/1 or -1/+1, found 2"),
    ],
)
def test_text_bad_lines(tmp_path, line, message):
    path = tmp_path / "ev.txt"
    path.write_text(f"0.1 1 2 1\n{line}\n0.3 1 2 0\n")
    with pytest.raises(InputError, match=f"^{re.escape(str(path))}: {re.escape(message)}$"):
        jio.read_events(path)


def test_text_short_line_balanced_by_long_one(tmp_path):
    # 3 + 5 columns add up to 2 x 4 values: the fast parser's count check alone would pass.
    path = tmp_path / "ev.txt"
    path.write_text("0.1 1 2 1\n0.2 3 4\n1 0.3 5 6 1\n")
    with pytest.raises(InputError, match="line 2: expected 4 columns 't x y p', found 3$"):
        jio.read_events(path)


# ------------------------------------------------------------------------------------------
# HDF5 reader


@pytest.fixture(scope="module")
def dsec_file(tmp_path_factory):
    """A DSEC-layout file as DSEC writes it: uint32 relative t, t_offset, no sensor size."""
    rng = np.random.default_rng(2)
    n = 60_000
    t_rel = np.sort(rng.integers(0, 3_000_000, n)).astype(np.uint32)
    x, y = rng.integers(0, 640, n).astype(np.uint16), rng.integers(0, 480, n).astype(np.uint16)
    p = rng.integers(0, 2, n).astype(np.uint8)
    t_offset = 1_650_000_000_123_456
    path = tmp_path_factory.mktemp("dsec") / "events.h5"
    _write_dsec(path, x, y, t_rel, p, t_offset)
    return path, dict(x=x, y=y, t=(t_rel.astype(np.int64) + t_offset) / 1e6, p=p)


def test_dsec_read(dsec_file):
    path, ref = dsec_file
    ev = jio.read_events(path)
    np.testing.assert_array_equal(ev.t, ref["t"])
    np.testing.assert_array_equal(ev.x, ref["x"])
    np.testing.assert_array_equal(ev.p, np.where(ref["p"] > 0, 1, -1))
    assert ev.sensor_size == (int(ref["x"].max()) + 1, int(ref["y"].max()) + 1)
    assert jio.read_events(path, sensor_size=(640, 480)).sensor_size == (640, 480)
    assert jio.stored_time_unit(path) == "us"


def test_dsec_t_range_matches_full_read(dsec_file):
    path, ref = dsec_file
    full = jio.read_events(path, sensor_size=(640, 480))
    t = ref["t"]
    rng = np.random.default_rng(3)
    cases = [(t[0], t[-1]), (t[0] - 1.0, t[0] + 1e-3), (t[123], t[40_000]), (t[-5], t[-1] + 1.0)]
    cases += [tuple(np.sort(rng.uniform(t[0], t[-1], 2))) for _ in range(5)]
    for t0, t1 in cases:
        sliced = jio.read_events(path, sensor_size=(640, 480), t_range=(t0, t1))
        same_events(sliced, full.time_slice(t0, t1))
        assert np.all((sliced.t >= t0) & (sliced.t < t1))


def test_dsec_t_range_reads_only_the_slice(dsec_file, monkeypatch):
    path, ref = dsec_file
    n = len(ref["t"])
    read = []
    original = h5py.Dataset.__getitem__

    def counting(self, args, new_dtype=None):
        out = original(self, args, new_dtype=new_dtype)
        read.append(np.size(out))
        return out

    monkeypatch.setattr(h5py.Dataset, "__getitem__", counting)
    t0, t1 = ref["t"][30_000], ref["t"][30_600]  # a 1 % slice
    ev = jio.read_events(path, sensor_size=(640, 480), t_range=(t0, t1))
    assert len(ev) == 600
    # 4 datasets x 600 events, plus two bisections (~20 single reads and <= 2 blocks of 4096).
    assert sum(read) < 4 * 600 + 2 * 4096 + 100 < n / 4


def test_flat_hdf5_layout(tmp_path):
    rng = np.random.default_rng(4)
    n = 500
    ts = np.sort(rng.uniform(10.0, 11.0, n))
    xs, ys = rng.integers(0, 30, n).astype(np.int16), rng.integers(0, 20, n).astype(np.int16)
    ps = rng.choice([-1, 1], n).astype(np.int8)
    path = tmp_path / "flat.h5"
    with h5py.File(path, "w") as f:
        g = f.create_group("events")
        g["xs"], g["ys"], g["ts"], g["ps"] = xs, ys, ts, ps
        f.attrs["sensor_resolution"] = np.array([20, 30])  # (height, width)
    ev = jio.read_events(path)
    np.testing.assert_array_equal(ev.t, ts)
    np.testing.assert_array_equal(ev.p, ps)
    assert ev.sensor_size == (30, 20)
    assert jio.stored_time_unit(path) == "s"
    sliced = jio.read_events(path, t_range=(10.25, 10.5))
    same_events(sliced, ev.time_slice(10.25, 10.5))
    # Root-level datasets, integer ts in us declared by an attribute, width/height attributes.
    path2 = tmp_path / "flat_us.h5"
    with h5py.File(path2, "w") as f:
        f["xs"], f["ys"], f["ps"] = xs, ys, ps
        f["ts"] = np.round(ts * 1e6).astype(np.int64)
        f["ts"].attrs["time_unit"] = "us"
        f.attrs["width"], f.attrs["height"] = 40, 25
    ev2 = jio.read_events(path2)
    np.testing.assert_allclose(ev2.t, ts, atol=0.5e-6, rtol=0)
    assert ev2.sensor_size == (40, 25) and jio.stored_time_unit(path2) == "us"
    # time_unit= overrides the attribute.
    np.testing.assert_allclose(jio.read_events(path2, time_unit="ns").t, ev2.t / 1e3, rtol=1e-15)


def test_hdf5_unsorted(tmp_path):
    path = tmp_path / "unsorted.h5"
    _write_dsec(path, [1, 2, 3], [0, 0, 0], [30, 10, 20], [1, 0, 1])
    with pytest.warns(UnsortedEventsWarning, match=re.escape(str(path))):
        ev = jio.read_events(path)
    np.testing.assert_array_equal(ev.x, [2, 3, 1])
    with pytest.raises(InputError, match=r"timestamps are not sorted, so a t_range cannot be found"):
        jio.read_events(path, t_range=(0.0, 1.0))


# ------------------------------------------------------------------------------------------
# npz reader


def test_npz_units_and_sensor(tmp_path):
    path = tmp_path / "ev.npz"
    np.savez(path, x=[0, 5], y=[1, 2], t=np.array([1_000, 3_000]), p=[True, False], time_unit="ms")
    ev = jio.read_events(path)
    np.testing.assert_array_equal(ev.t, [1.0, 3.0])
    np.testing.assert_array_equal(ev.p, [1, -1])
    assert ev.sensor_size == (6, 3) and jio.stored_time_unit(path) == "ms"
    np.testing.assert_array_equal(jio.read_events(path, time_unit="s").t, [1000.0, 3000.0])
    np.testing.assert_array_equal(jio.read_events(path, t_range=(2.0, 5.0)).t, [3.0])


# ------------------------------------------------------------------------------------------
# Bad input: one line naming the file and the problem


def _npz(tmp_path, name="bad.npz", **overrides):
    arrays = dict(x=[1, 2, 3], y=[1, 1, 1], t=[0.1, 0.2, 0.3], p=[0, 1, 1], sensor_size=[4, 4])
    arrays.update(overrides)
    path = tmp_path / name
    np.savez(path, **{k: np.asarray(v) for k, v in arrays.items() if v is not None})
    return path


def _raises(path, message, **kwargs):
    with pytest.raises(InputError) as info:
        jio.read_events(path, **kwargs)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(f"{path}: "), text
    assert re.search(message, text), text
    return text


def test_missing_directory_unknown(tmp_path):
    _raises(tmp_path / "nope.h5", "no such file$")
    _raises(tmp_path, "is a directory")
    (tmp_path / "ev.xyz").write_text("0.1 1 1 1\n")  # .dat is Prophesee DAT
    _raises(tmp_path / "ev.xyz", r"unknown event file extension '\.xyz'; known: \.aedat4, \.csv")
    _raises(tmp_path / "ev.xyz", r"unknown event file format 'xml'", format="xml")


def test_permission_denied(tmp_path, monkeypatch):
    path = _npz(tmp_path)

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    # As root, chmod cannot make a file unreadable; simulate the OS refusing instead.
    monkeypatch.setattr(_files, "open", refuse, raising=False)
    _raises(path, r"permission denied \(cannot read the file\)$")


def test_permission_denied_for_real(tmp_path):
    path = _npz(tmp_path)
    path.chmod(0)
    try:
        if os.access(path, os.R_OK):
            pytest.skip("running as root: file permissions do not stop reads")
        _raises(path, r"permission denied")
    finally:
        path.chmod(0o644)


def test_truncated_aedat4(tmp_path, shared_data):
    data = (shared_data / LAB).read_bytes()
    (tmp_path / "cut.aedat4").write_bytes(data[: len(data) // 2])
    _raises(tmp_path / "cut.aedat4", r"cannot read as AEDAT4 \(failed to fill whole buffer\); truncated or corrupt\?$")
    with pytest.raises(InputError, match=r"cut\.aedat4: cannot read as AEDAT4"):
        jio.read_frames(tmp_path / "cut.aedat4")
    with pytest.raises(InputError, match=r"cut\.aedat4: cannot read as AEDAT4"):
        jio.read_recording(tmp_path / "cut.aedat4")


def test_corrupt_files(tmp_path):
    (tmp_path / "junk.aedat4").write_bytes(b"not an aedat file" * 10)
    _raises(tmp_path / "junk.aedat4", r"cannot read as AEDAT4 \(.*wrong magic number.*\)")
    (tmp_path / "junk.h5").write_bytes(b"\x00garbage" * 100)
    _raises(tmp_path / "junk.h5", r"cannot read as HDF5 \(.*\); truncated or corrupt\?$")
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 garbage")
    _raises(tmp_path / "junk.npz", r"cannot read as npz")
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["images"] = np.zeros(3)
    _raises(tmp_path / "other.h5", r"no event datasets: expected events/\{x,y,t,p\} \(DSEC\) or xs, ys, ts, ps; found images$")
    with pytest.raises(InputError, match=r"junk\.aedat4: cannot read as AEDAT4 \(.*wrong magic number"):
        jio.read_frames(tmp_path / "junk.aedat4")
    with pytest.raises(InputError, match=r"other\.h5: unknown frame file extension '\.h5'; known: \.aedat4$"):
        jio.read_frames(tmp_path / "other.h5")


def test_empty_event_sets(tmp_path):
    (tmp_path / "empty.txt").write_text("# header only\n")
    _raises(tmp_path / "empty.txt", "contains no events$")
    _raises(_npz(tmp_path, x=[], y=[], t=[], p=[]), "contains no events$")
    _raises(_npz(tmp_path), r"contains no events with 5\.0 <= t < 6\.0 s$", t_range=(5.0, 6.0))
    _raises(_npz(tmp_path), r"t_range must be finite with t1 > t0, got \(0\.3, 0\.1\)", t_range=(0.3, 0.1))


def test_bad_values(tmp_path):
    _raises(_npz(tmp_path, t=[0.1, np.nan, 0.3]), "t contains NaN or inf$")
    _raises(_npz(tmp_path, x=[1.0, np.inf, 2.0]), "x contains NaN or inf$")
    _raises(_npz(tmp_path, p=[0.0, np.nan, 1.0]), "polarity contains NaN or inf$")
    _raises(_npz(tmp_path, p=[0, 2, 1]), r"polarity values must be 0/1, -1/\+1 or booleans, found \{0, 1, 2\}$")
    _raises(_npz(tmp_path, p=[-1, 0, 1]), r"found \{-1, 0, 1\}$")
    _raises(_npz(tmp_path, x=[1, 2, 4]), r"1 events lie outside the 4x4 sensor \(x in \[1, 4\], y in \[1, 1\]\)$")
    _raises(_npz(tmp_path), r"events lie outside the 2x2 sensor", sensor_size=(2, 2))
    _raises(_npz(tmp_path, t=np.array(["a", "b", "c"])), "t must be numeric, got dtype <U1$")
    _raises(_npz(tmp_path, y=None), r"npz archive lacks arrays y \(has x, t, p, sensor_size\)$")
    _raises(_npz(tmp_path), r"time unit must be one of s, ms, us, ns, got 'min'$", time_unit="min")
    _raises(_npz(tmp_path, time_unit="fortnights"), r"got 'fortnights' \(stored in the file\)$")


def test_unsorted_events_are_sorted_with_warning(tmp_path):
    path = _npz(tmp_path, t=[0.3, 0.1, 0.2])
    with pytest.warns(UnsortedEventsWarning, match=rf"{re.escape(str(path))}: timestamps were not sorted"):
        ev = jio.read_events(path)
    np.testing.assert_array_equal(ev.t, [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(ev.x, [2, 3, 1])


def test_write_refusals_leave_nothing(tmp_path, synthetic):
    with pytest.raises(InputError, match=r"out\.aedat4: cannot write AEDAT4: the aedat package only decodes"):
        jio.write_events(tmp_path / "out.aedat4", synthetic)
    with pytest.raises(InputError, match=r"no events to write"):
        jio.write_events(tmp_path / "out.h5", synthetic.time_slice(0.0, 1.0))
    with pytest.raises(InputError, match=r"output directory .*missing does not exist"):
        jio.write_events(tmp_path / "missing" / "out.h5", synthetic)
    with pytest.raises(InputError, match=r"unknown event file extension '\.xyz'"):
        jio.write_events(tmp_path / "out.xyz", synthetic)
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_previous_file(tmp_path, synthetic, monkeypatch):
    path = tmp_path / "ev.npz"
    path.write_bytes(b"previous")

    def failing(tmp, events):
        tmp.write_bytes(b"partial")
        raise OSError("disk full")

    monkeypatch.setitem(jio.WRITERS, "npz", failing)
    with pytest.raises(InputError, match=r"ev\.npz: cannot write as npz \(disk full\)"):
        jio.write_events(path, synthetic)
    assert [q.name for q in tmp_path.iterdir()] == ["ev.npz"] and path.read_bytes() == b"previous"


def test_atomic_write(tmp_path):
    path = tmp_path / "out.txt"
    with jio.atomic_write(path) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".txt" and not path.exists()
        tmp.write_text("done")
    assert path.read_text() == "done" and len(list(tmp_path.iterdir())) == 1
    with pytest.raises(RuntimeError, match="boom"):
        with jio.atomic_write(path) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert path.read_text() == "done" and len(list(tmp_path.iterdir())) == 1


# ------------------------------------------------------------------------------------------
# Images


@pytest.fixture(scope="module")
def rgb_image():
    rng = np.random.default_rng(5)
    return rng.integers(0, 65536, (12, 17, 3)).astype(np.uint16)


@pytest.mark.parametrize("ext", [".png", ".tif"])
@pytest.mark.parametrize("depth", [8, 16])
@pytest.mark.parametrize("channels", [1, 3])
def test_image_round_trip(tmp_path, rgb_image, ext, depth, channels):
    dtype = np.uint8 if depth == 8 else np.uint16
    src = (rgb_image >> (16 - depth)).astype(dtype)
    src = src[..., 0] if channels == 1 else src
    path = tmp_path / f"in{ext}"
    cv2.imwrite(str(path), src[..., ::-1] if channels == 3 else src)  # OpenCV stores BGR
    image, info = jio.read_image(path)
    assert info == jio.ImageInfo(depth, channels)
    assert image.dtype == np.float32 and image.shape == src.shape
    np.testing.assert_array_equal(image, src / np.float32(np.iinfo(dtype).max))  # RGB order
    out = tmp_path / f"out{ext}"
    jio.write_image(out, image, like=info)
    np.testing.assert_array_equal(cv2.imread(str(out), cv2.IMREAD_UNCHANGED), cv2.imread(str(path), cv2.IMREAD_UNCHANGED))
    assert jio.read_image(out)[1] == info


def test_image_npy_and_conversions(tmp_path):
    rng = np.random.default_rng(6)
    img = rng.uniform(0, 1, (9, 11, 3)).astype(np.float32)
    np.save(tmp_path / "in.npy", img)
    back, info = jio.read_image(tmp_path / "in.npy")
    assert info == jio.ImageInfo("float", 3)
    np.testing.assert_array_equal(back, img)
    jio.write_image(tmp_path / "out.npy", back, like=info)
    np.testing.assert_array_equal(np.load(tmp_path / "out.npy"), img)
    # A float input written as PNG becomes 16-bit (PNG has no float), as TIFF stays float.
    jio.write_image(tmp_path / "out.png", back, like=info)
    assert jio.read_image(tmp_path / "out.png")[1] == jio.ImageInfo(16, 3)
    jio.write_image(tmp_path / "out.tif", back, like=info)
    np.testing.assert_array_equal(jio.read_image(tmp_path / "out.tif")[0], img)
    # Channel conversion follows `like`: grey by BT.601 luma (OpenCV's), RGB by replication.
    jio.write_image(tmp_path / "grey.png", back, like=jio.ImageInfo(8, 1))
    ref = cv2.cvtColor(np.round(img * 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)
    got = cv2.imread(str(tmp_path / "grey.png"), cv2.IMREAD_UNCHANGED)
    assert got.shape == ref.shape and np.abs(got.astype(int) - ref).max() <= 1
    jio.write_image(tmp_path / "rgb.png", back[..., 0], like=jio.ImageInfo(8, 3))
    rgb = jio.read_image(tmp_path / "rgb.png")[0]
    np.testing.assert_array_equal(rgb[..., 0], rgb[..., 2])
    # Without `like`: 8-bit, values clipped to [0, 1].
    jio.write_image(tmp_path / "clip.png", np.array([[-0.5, 0.5, 2.0]]))
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "clip.png"), cv2.IMREAD_UNCHANGED), [[0, 128, 255]])
    # RGBA loses its alpha, keeps its colour.
    bgra = np.dstack([np.full((4, 5), 10, np.uint8), np.full((4, 5), 20, np.uint8), np.full((4, 5), 30, np.uint8), np.full((4, 5), 99, np.uint8)])
    cv2.imwrite(str(tmp_path / "rgba.png"), bgra)
    rgba, info = jio.read_image(tmp_path / "rgba.png")
    assert info == jio.ImageInfo(8, 3)
    np.testing.assert_array_equal(rgba[0, 0], np.array([30, 20, 10], np.float32) / 255)


def _image_raises(path, message):
    with pytest.raises(InputError) as info:
        jio.read_image(path)
    text = str(info.value)
    assert text.startswith(f"{path}: ") and re.search(message, text), text


def test_bad_images(tmp_path):
    _image_raises(tmp_path / "none.png", "no such file$")
    (tmp_path / "junk.png").write_bytes(b"\x89PNG garbage")
    _image_raises(tmp_path / "junk.png", r"not a readable image \(corrupt, truncated or unsupported\)$")
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), np.zeros((40, 40), np.uint8))
    (tmp_path / "cut.png").write_bytes(good.read_bytes()[:30])
    _image_raises(tmp_path / "cut.png", "not a readable image")
    np.save(tmp_path / "str.npy", np.array([["a", "b"], ["c", "d"]]))
    _image_raises(tmp_path / "str.npy", "image has dtype <U1; expected uint8, uint16 or float$")
    np.save(tmp_path / "obj.npy", np.array([None, 1], dtype=object))
    _image_raises(tmp_path / "obj.npy", r"not a readable \.npy array")
    np.save(tmp_path / "4d.npy", np.zeros((2, 3, 4, 5), np.float32))
    _image_raises(tmp_path / "4d.npy", r"image must be \[h, w\] or \[h, w, 1\|3\|4\] and non-empty, got shape \(2, 3, 4, 5\)$")
    np.save(tmp_path / "big.npy", np.full((3, 3), 255.0))
    _image_raises(tmp_path / "big.npy", r"float image values must lie in \[0, 1\], found \[255, 255\]")
    np.save(tmp_path / "nan.npy", np.array([[0.5, np.nan]]))
    _image_raises(tmp_path / "nan.npy", "image contains NaN or inf$")
    (tmp_path / "image.gif").write_bytes(b"GIF89a")
    _image_raises(tmp_path / "image.gif", r"unknown image extension '\.gif'")
    with pytest.raises(InputError, match=r"out\.png: image to write contains NaN or inf$"):
        jio.write_image(tmp_path / "out.png", np.array([[np.nan]]))
    with pytest.raises(InputError, match=r"out\.jpg: \.jpg holds 8-bit images only; this image is 16-bit"):
        jio.write_image(tmp_path / "out.jpg", np.zeros((2, 2)), like=jio.ImageInfo(16, 1))
    assert not (tmp_path / "out.png").exists() and not (tmp_path / "out.jpg").exists()


# ------------------------------------------------------------------------------------------
# API surface


def test_api_surface_and_keyword_only_options():
    for name in ("read_events", "write_events", "read_frames", "read_recording", "read_image",
                 "write_image", "atomic_write", "stored_time_unit", "Frames", "ImageInfo"):
        assert getattr(jaxdeblur, name) is getattr(jio, name)
    params = inspect.signature(jio.read_events).parameters
    assert list(params) == ["path", "time_unit", "sensor_size", "t_range", "format"]
    for name in ("time_unit", "sensor_size", "t_range", "format"):
        assert params[name].kind is inspect.Parameter.KEYWORD_ONLY and params[name].default is None
    assert inspect.signature(jio.write_events).parameters["format"].kind is inspect.Parameter.KEYWORD_ONLY
    assert inspect.signature(jio.write_image).parameters["like"].kind is inspect.Parameter.KEYWORD_ONLY
