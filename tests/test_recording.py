"""Streaming recordings: open_recording / iter_frames against whole reads, the HDF5 layout, the
AEDAT4 rolling buffer (real files and a scrambled synthetic packet stream), and bad inputs."""

import inspect
import re

import h5py
import numpy as np
import pytest

import jaxdeblur
from jaxdeblur import Events, InputError
from jaxdeblur import io as jio
from jaxdeblur import _files
from jaxdeblur._recording import Aedat4Recording
from helpers.checks import same_events

LAB = "davis346_lab_static.aedat4"
TRAFFIC = "davis346_traffic_static.aedat4"
T0_US = 1_600_000_000_000_000  # an absolute (Unix-like) clock, as DV and DSEC write


def _raises(call, path, message):
    """`call()` raises a one-line InputError that starts with the file name and matches `message`."""
    with pytest.raises(InputError) as info:
        call()
    text = str(info.value)
    assert "\n" not in text and text.startswith(f"{path}: "), text
    assert re.search(message, text), text


# ------------------------------------------------------------------------------------------
# A small synthetic recording on a 1 us grid (exact round trips)


@pytest.fixture(scope="module")
def synthetic():
    """20 k events over 0.2 s (64x48), 6 frames added out of time order, two overlapping."""
    rng = np.random.default_rng(1)
    n = 20_000
    t_us = T0_US + np.sort(rng.integers(0, 200_000, n))
    events = Events(rng.integers(0, 64, n), rng.integers(0, 48, n), t_us / 1e6, rng.integers(0, 2, n), (64, 48))
    begin_us = T0_US + np.array([90_000, 10_000, 50_000, 52_000, 130_000, 170_000])
    end_us = begin_us + np.array([8_000, 8_000, 12_000, 3_000, 8_000, 40_000])  # last one runs past the events
    images = rng.integers(0, 65536, (6, 48, 64), dtype=np.uint16)
    order = np.argsort(begin_us, kind="stable")
    return dict(events=events, images=images, begin=begin_us / 1e6, end=end_us / 1e6,
                stamps=(begin_us + 1000) / 1e6, order=order)


@pytest.fixture(scope="module")
def synthetic_path(tmp_path_factory, synthetic):
    path = tmp_path_factory.mktemp("rec") / "synthetic.h5"
    s = synthetic
    jaxdeblur.write_recording(path, s["events"], s["images"], s["begin"], s["end"], timestamps=s["stamps"])
    return path


def test_hdf5_round_trip(synthetic, synthetic_path):
    s = synthetic
    with jaxdeblur.open_recording(synthetic_path) as rec:
        assert isinstance(rec, jaxdeblur.Recording) and rec.format == "hdf5"
        assert rec.sensor_size == (64, 48) and len(rec) == rec.n_frames == 6
        assert rec.frame_shape == (48, 64) and rec.channels == 1 and rec.n_events == 20_000
        assert rec.event_time_range == (s["events"].t[0], s["events"].t[-1])
        # frames come back sorted by exposure begin, times exact on the us grid
        np.testing.assert_array_equal(rec.exposures[:, 0], s["begin"][s["order"]])
        np.testing.assert_array_equal(rec.exposures[:, 1], s["end"][s["order"]])
        np.testing.assert_array_equal(rec.timestamps, s["stamps"][s["order"]])
        frames = list(rec.iter_frames(margin=0.004))
    assert [f.index for f in frames] == list(range(6))
    for f in frames:
        k = s["order"][f.index]
        assert (f.t_begin, f.t_end, f.timestamp) == (s["begin"][k], s["end"][k], s["stamps"][k])
        np.testing.assert_array_equal(f.image, s["images"][k] / np.float32(65535))
        assert f.image.dtype == np.float32
        same_events(f.events, s["events"].time_slice(f.t_begin - 0.004, f.t_end + 0.004))
        assert len(f.events) > 0
    # the file is a DSEC event file too, and read_recording reads it whole
    same_events(jio.read_events(synthetic_path), s["events"])
    events, fr = jio.read_recording(synthetic_path)
    same_events(events, s["events"])
    np.testing.assert_array_equal(fr.images, s["images"][s["order"]] / np.float32(65535))
    np.testing.assert_array_equal(fr.exposure_begin, s["begin"][s["order"]])


def test_hdf5_layout_as_documented(synthetic, synthetic_path):
    s = synthetic
    with h5py.File(synthetic_path) as f:
        t = f["events/t"][:]
        assert t.dtype == np.int64 and t[0] == 0 and f["t_offset"][()] == s["events"].t[0] * 1e6
        assert f["events/t"].attrs["time_unit"] == "us" and f["events/x"].dtype == np.uint16
        np.testing.assert_array_equal(np.unique(f["events/p"][:]), [0, 1])
        # DSEC's index, as write_events writes it
        ms = f["ms_to_idx"][:]
        np.testing.assert_array_equal(ms, np.searchsorted(t, 1000 * np.arange(t[-1] // 1000 + 2)))
        assert f["frames/images"].dtype == np.uint16 and f["frames/images"].chunks == (1, 48, 64)
        offset = f["t_offset"][()]
        # frames in the order added, times in us relative to t_offset
        np.testing.assert_array_equal(f["frames/exposure_begin_us"][:] + offset, np.round(s["begin"] * 1e6))
        np.testing.assert_array_equal(f["frames/timestamp_us"][:] + offset, np.round(s["stamps"] * 1e6))
        assert (f.attrs["width"], f.attrs["height"]) == (64, 48)


def test_writer_in_pieces_matches_one_shot(tmp_path, synthetic, synthetic_path):
    s = synthetic
    ev = s["events"]
    path = tmp_path / "pieces.hdf5"
    cuts = [0, 1, 777, 5000, 5001, 12_345, len(ev)]  # pieces of 1 event and pieces across ms
    with jaxdeblur.RecordingWriter(path, (64, 48)) as w:
        for k in range(6):
            a, b = cuts[k], cuts[k + 1]
            w.add_events(Events(ev.x[a:b], ev.y[a:b], ev.t[a:b], ev.p[a:b], ev.sensor_size))
            w.add_frame(s["images"][k], s["begin"][k], s["end"][k], timestamp=s["stamps"][k])
    with h5py.File(path) as f, h5py.File(synthetic_path) as g:
        for name in ("events/x", "events/y", "events/t", "events/p", "ms_to_idx", "t_offset",
                     "frames/images", "frames/exposure_begin_us", "frames/exposure_end_us", "frames/timestamp_us"):
            np.testing.assert_array_equal(f[name][()], g[name][()], err_msg=name)


def test_rgb_float_and_simulated_sequence(tmp_path):
    """A moving simulated scene (float frames, events off the us grid) as RGB: slices equal the
    whole read's, images come back exactly (float32 stored as is)."""
    seq = jaxdeblur.simulate_sequence(np.random.default_rng(0).random((120, 120)), "circle", n_frames=3,
                                      sensor_size=(40, 30), exposure=0.01, frame_interval=0.02,
                                      blur_length=6, seed=0)
    rgb = np.stack([np.stack([f.blurred, f.blurred ** 2, 1 - f.blurred], -1) for f in seq.frames]).astype(np.float32)
    path = tmp_path / "seq.h5"
    jaxdeblur.write_recording(path, seq.events, rgb, [f.t_begin for f in seq.frames], [f.t_end for f in seq.frames])
    events, _ = jio.read_recording(path)
    # stored at 1 us: the times read back are the simulated ones rounded to the us grid
    np.testing.assert_allclose(events.t, seq.events.t, rtol=0, atol=0.5e-6 + 1e-12)
    with jaxdeblur.open_recording(path) as rec:
        assert rec.frame_shape == (30, 40, 3) and rec.channels == 3
        for f in rec.iter_frames(margin=0.005):
            np.testing.assert_array_equal(f.image, rgb[f.index])
            assert f.t_begin == seq.frames[f.index].t_begin
            same_events(f.events, events.time_slice(f.t_begin - 0.005, f.t_end + 0.005))
            assert len(f.events) > 1000


def test_start_stop_and_margin(synthetic, synthetic_path):
    s = synthetic
    with jaxdeblur.open_recording(synthetic_path) as rec:
        full = list(rec.iter_frames())
        assert [f.index for f in rec.iter_frames(2, 4)] == [2, 3]
        assert [f.index for f in rec.iter_frames(-2)] == [4, 5]
        assert [f.index for f in rec.iter_frames(4, 100)] == [4, 5]
        assert list(rec.iter_frames(3, 3)) == []
        part = list(rec.iter_frames(1, 5, margin=0.0))
        for f in part:
            same_events(f.events, full[f.index].events)
            np.testing.assert_array_equal(f.image, full[f.index].image)
        # the margin widens the slice on both sides, exactly
        wide = next(rec.iter_frames(1, 2, margin=0.003))
        ev = s["events"]
        assert len(wide.events) == np.count_nonzero((ev.t >= wide.t_begin - 0.003) & (ev.t < wide.t_end + 0.003))
        assert len(wide.events) > len(full[1].events)
        for bad in (-1e-3, float("nan"), float("inf")):
            _raises(lambda: rec.iter_frames(margin=bad), synthetic_path, "margin must be finite and >= 0")


def test_events_between_and_empty_frames(tmp_path, synthetic, synthetic_path):
    ev = synthetic["events"]
    with jaxdeblur.open_recording(synthetic_path) as rec:
        t0, t1 = ev.t[100] + 3e-7, ev.t[9000]
        same_events(rec.events_between(t0, t1), ev.time_slice(t0, t1))
        same_events(rec.events_between(-np.inf, np.inf), ev)
        empty = rec.events_between(ev.t[-1] + 1, ev.t[-1] + 2)
        assert len(empty) == 0 and empty.sensor_size == (64, 48)
        _raises(lambda: rec.events_between(2.0, 1.0), synthetic_path, "needs t0 <= t1")
    # a frame whose exposure holds no events gets a zero-length Events of the sensor's size
    path = tmp_path / "gap.h5"
    jaxdeblur.write_recording(path, ev, synthetic["images"][:2], [ev.t[0], ev.t[-1] + 1.0], [ev.t[0] + 0.01, ev.t[-1] + 1.01])
    with jaxdeblur.open_recording(path) as rec:
        first, second = rec.iter_frames()
        assert len(first.events) > 0 and len(second.events) == 0 and second.events.sensor_size == (64, 48)


# ------------------------------------------------------------------------------------------
# Real AEDAT4 recordings


@pytest.fixture(scope="module")
def traffic(shared_data):
    return jio.read_recording(shared_data / TRAFFIC)


@pytest.mark.parametrize("name, margin", [(TRAFFIC, 0.0), (TRAFFIC, 0.03), (LAB, 0.0), (LAB, 0.01)])
def test_aedat4_frames_match_whole_read(shared_data, name, margin):
    """margin 0.03 s on traffic (frames 40 ms apart): every event window overlaps its neighbours'."""
    events, frames = jio.read_recording(shared_data / name)
    with jaxdeblur.open_recording(shared_data / name) as rec:
        assert rec.format == "aedat4" and rec.sensor_size == (346, 260) and len(rec) == len(frames)
        assert rec.frame_shape == (260, 346) and rec.n_events == len(events)
        assert rec.event_time_range == (events.t[0], events.t[-1])
        np.testing.assert_array_equal(rec.exposures, np.stack([frames.exposure_begin, frames.exposure_end], 1))
        np.testing.assert_array_equal(rec.timestamps, frames.timestamps)
        n = 0
        for f in rec.iter_frames(margin=margin):
            assert f.index == n
            np.testing.assert_array_equal(f.image, frames.images[n])
            same_events(f.events, events.time_slice(f.t_begin - margin, f.t_end + margin))
            n += 1
        assert n == len(frames)
        t0, t1 = frames.exposure_begin[1], frames.exposure_end[-1] - 1e-3
        same_events(rec.events_between(t0, t1), events.time_slice(t0, t1))


def test_aedat4_rolling_buffer_stays_small(shared_data, traffic):
    events, frames = traffic
    with jaxdeblur.open_recording(shared_data / TRAFFIC) as rec:
        sizes = [len(f.events) for f in rec.iter_frames(margin=0.01)]
        peak = rec.peak_buffered_events
        # 78,830 events over 59 frames: the buffer holds a couple of 10 ms packets, not the file
        assert max(sizes) <= peak < len(events) / 20
        part = list(rec.iter_frames(30, 33, margin=0.01))
        assert [f.index for f in part] == [30, 31, 32] and rec.peak_buffered_events < len(events) / 20
        for f in part:
            same_events(f.events, events.time_slice(f.t_begin - 0.01, f.t_end + 0.01))


# ------------------------------------------------------------------------------------------
# The AEDAT4 streaming logic on a scrambled synthetic packet stream


class _FakeAedat(Aedat4Recording):
    """`Aedat4Recording` fed from a list of packets instead of a file."""

    def __init__(self, stream, stamps_us, sensor_size):
        self.path, self.format, self._closed = "fake.aedat4", "aedat4", False
        self.peak_buffered_events = 0
        self.sensor_size, self.frame_shape = sensor_size, (4, 5)
        self._stream = stream
        order = self._set_frames(np.asarray(stamps_us, np.float64))
        self._rank = np.empty(len(order), np.int64)
        self._rank[order] = np.arange(len(order))

    def _packets(self):
        yield from self._stream


def _scrambled_stream(rng, late_packet: bool = False):
    """Events in 1 ms packets over 0.1 s; 12 frames of varied, overlapping exposures whose frame
    packets come in the file out of order, some before and some well after their events."""
    n = 30_000
    t = np.sort(rng.uniform(0.0, 0.1, n))
    x, y, on = rng.integers(0, 5, n).astype(np.uint16), rng.integers(0, 4, n).astype(np.uint16), rng.random(n) < 0.5
    begin = np.sort(rng.uniform(0.0, 0.09, 12))
    end = begin + rng.uniform(0.001, 0.02, 12)
    stamps = np.stack([begin, begin, end], 1) * 1e6
    file_order = rng.permutation(12)  # frame k of the file is frame file_order[k] in time
    # a frame packet appears in the file somewhere between 5 ms before and 15 ms after its end
    appear = end[file_order] + rng.uniform(-0.005, 0.015, 12)
    edges = np.searchsorted(t, np.arange(0, 0.101, 0.001))
    items = [(t[a], ("events", (t[a:b], x[a:b], y[a:b], on[a:b]))) for a, b in zip(edges[:-1], edges[1:]) if b > a]
    pixels = {k: rng.integers(0, 256, (4, 5), dtype=np.uint8) for k in range(12)}
    items += [(appear[k], ("frame", (k, pixels[k]))) for k in range(12)]
    items.sort(key=lambda it: it[0])
    stream = [it[1] for it in items]
    if late_packet:  # move the packet holding t = 50 ms to the end of the file
        j = next(i for i, s in enumerate(stream) if s[0] == "events" and s[1][0][0] >= 0.05)
        stream.append(stream.pop(j))
    ev = Events(x.astype(np.int32), y.astype(np.int32), t, on, (5, 4))
    return stream, stamps[file_order], ev, pixels, file_order


def test_streaming_scrambled_frames_and_overlaps():
    rng = np.random.default_rng(7)
    stream, stamps_file, ev, pixels, file_order = _scrambled_stream(rng)
    rec = _FakeAedat(stream, stamps_file, (5, 4))
    begin = rec.exposures[:, 0]
    assert np.all(np.diff(begin) >= 0)
    for margin in (0.0, 0.004):
        got = list(rec.iter_frames(margin=margin))
        assert [f.index for f in got] == list(range(12))
        for f in got:
            same_events(f.events, ev.time_slice(f.t_begin - margin, f.t_end + margin))
            k = int(np.flatnonzero(rec._rank == f.index)[0])  # its packet in the file
            np.testing.assert_array_equal(f.image, pixels[k] / np.float32(255))
        # bounded by what is in flight, not the 30 k events of the stream
        assert rec.peak_buffered_events < len(ev) / 2
    got = list(rec.iter_frames(5, 8, margin=0.002))
    assert [f.index for f in got] == [5, 6, 7]
    for f in got:
        same_events(f.events, ev.time_slice(f.t_begin - 0.002, f.t_end + 0.002))


def test_streaming_refuses_events_that_arrive_too_late():
    stream, stamps_file, _, _, _ = _scrambled_stream(np.random.default_rng(7), late_packet=True)
    rec = _FakeAedat(stream, stamps_file, (5, 4))
    _raises(lambda: list(rec.iter_frames()), "fake.aedat4", "event packets are out of time order")


# ------------------------------------------------------------------------------------------
# Bad input


def test_bad_files(tmp_path, shared_data, synthetic):
    op = jaxdeblur.open_recording
    _raises(lambda: op(tmp_path / "nope.h5"), tmp_path / "nope.h5", "no such file$")
    (tmp_path / "rec.txt").write_text("0 1 2 1\n")
    _raises(lambda: op(tmp_path / "rec.txt"), tmp_path / "rec.txt",
            r"unknown recording extension '\.txt'; known: \.aedat4, \.h5, \.hdf5$")
    data = (shared_data / TRAFFIC).read_bytes()
    (tmp_path / "cut.aedat4").write_bytes(data[: len(data) // 2])
    _raises(lambda: op(tmp_path / "cut.aedat4"), tmp_path / "cut.aedat4", r"cannot read as AEDAT4 .*truncated or corrupt\?$")
    (tmp_path / "junk.aedat4").write_bytes(b"not an aedat file" * 10)
    _raises(lambda: op(tmp_path / "junk.aedat4"), tmp_path / "junk.aedat4", "cannot read as AEDAT4")
    # an event file is not a recording
    jio.write_events(tmp_path / "events.h5", synthetic["events"])
    _raises(lambda: op(tmp_path / "events.h5"), tmp_path / "events.h5", "not a recording: no frames/images dataset")
    _raises(lambda: jio.read_recording(tmp_path / "events.h5"), tmp_path / "events.h5", "not a recording")
    # truncated HDF5
    s = synthetic
    jaxdeblur.write_recording(tmp_path / "ok.h5", s["events"], s["images"], s["begin"], s["end"])
    whole = (tmp_path / "ok.h5").read_bytes()
    (tmp_path / "cut.h5").write_bytes(whole[: len(whole) // 3])
    _raises(lambda: op(tmp_path / "cut.h5"), tmp_path / "cut.h5", r"cannot read as HDF5 .*truncated or corrupt\?$")


def _edit(path, src, change):
    path.write_bytes(src.read_bytes())
    with h5py.File(path, "a") as f:
        change(f)
    return path


def test_bad_hdf5_layouts(tmp_path, synthetic_path):
    op = jaxdeblur.open_recording

    def drop_end(f):
        del f["frames/exposure_end_us"]

    def short_begin(f):
        del f["frames/exposure_begin_us"]
        f["frames/exposure_begin_us"] = np.zeros(3, np.int64)

    def reversed_exposure(f):
        e = f["frames/exposure_end_us"][:]
        e[2] = f["frames/exposure_begin_us"][2]
        f["frames/exposure_end_us"][...] = e

    def no_events(f):
        for k in "xytp":
            del f[f"events/{k}"]
            f[f"events/{k}"] = np.zeros(0, np.int64)

    cases = [
        (drop_end, r"recording lacks frames/exposure_end_us$"),
        (short_begin, r"frames/exposure_begin_us must be \[6\] numeric"),
        (reversed_exposure, r"frame 2 has exposure end <= begin"),
        (no_events, r"contains no events$"),
    ]
    for k, (change, message) in enumerate(cases):
        path = _edit(tmp_path / f"bad{k}.h5", synthetic_path, change)
        _raises(lambda: op(path), path, message)


def test_writer_refusals_leave_no_file(tmp_path, synthetic):
    ev = synthetic["events"]
    img = synthetic["images"][0]
    path = tmp_path / "w.h5"

    def write(body):
        with jaxdeblur.RecordingWriter(path, (64, 48)) as w:
            body(w)

    _raises(lambda: write(lambda w: w.add_frame(img, 0.0, 1.0)), path, "no events were added")
    _raises(lambda: write(lambda w: w.add_events(ev)), path, "no frames were added")

    def backwards(w):
        w.add_events(ev.time_slice(ev.t[5000], ev.t[-1] + 1))
        w.add_events(ev.time_slice(ev.t[0], ev.t[100]))

    _raises(lambda: write(backwards), path, "events must be added in time order")
    _raises(lambda: write(lambda w: (w.add_frame(img, 0.0, 1.0), w.add_frame(img[:10], 1.0, 2.0))), path,
            r"frame 1 is \(10, 64\) uint16, frame 0 is \(48, 64\) uint16")
    _raises(lambda: write(lambda w: w.add_frame(img, 1.0, 1.0)), path, r"t_end > t_begin")
    _raises(lambda: write(lambda w: w.add_frame(img.astype(np.float32), 0.0, 1.0)), path, r"float but not finite in \[0, 1\]")
    _raises(lambda: write(lambda w: w.add_events(Events([1], [1], [0.0], [1], (10, 10)))), path, "events are for a")
    _raises(lambda: jaxdeblur.write_recording(path, ev, synthetic["images"], [0.0], [1.0]), path, "6 images need 6")
    assert list(tmp_path.iterdir()) == []  # atomic: nothing left behind, not even a temp file
    # an exception in the caller's block also leaves nothing
    with pytest.raises(RuntimeError):
        with jaxdeblur.RecordingWriter(path, (64, 48)) as w:
            w.add_events(ev)
            w.add_frame(img, 0.0, 1.0)
            raise RuntimeError("caller failed")
    assert list(tmp_path.iterdir()) == []


def test_closed_recording(synthetic_path):
    rec = jaxdeblur.open_recording(synthetic_path)
    it = rec.iter_frames()
    next(it)
    rec.close()
    rec.close()
    _raises(lambda: rec.iter_frames(), synthetic_path, "has been closed")
    _raises(lambda: next(it), synthetic_path, "has been closed")
    _raises(lambda: rec.events_between(0, 1), synthetic_path, "has been closed")
    with pytest.raises(TypeError, match="open_recording"):
        jaxdeblur.Recording()


def test_public_names_and_signatures():
    for name in ("open_recording", "write_recording", "Recording", "RecordingFrame", "RecordingWriter"):
        assert hasattr(jaxdeblur, name), name

    def positional(f):
        return [p.name for p in inspect.signature(f).parameters.values()
                if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]

    assert positional(jaxdeblur.open_recording) == ["path"]
    assert positional(jaxdeblur.write_recording) == ["path", "events", "images", "exposure_begin", "exposure_end"]
    assert positional(jaxdeblur.Recording.iter_frames) == ["self", "start", "stop"]
    assert positional(jaxdeblur.RecordingWriter) == ["path", "sensor_size"]
    assert jaxdeblur.RecordingFrame._fields == ("index", "image", "t_begin", "t_end", "events", "timestamp")


def test_hdf5_slices_use_and_check_the_ms_index(tmp_path, synthetic_path, monkeypatch):
    """Slices come from DSEC's ms_to_idx where it is right (no bisection at all), from the
    bisection where it is stale or absent: the same events every way."""
    with jaxdeblur.open_recording(synthetic_path) as rec:
        reference = [f.events for f in rec.iter_frames(margin=0.002)]
    bisections = []
    plain = _files.h5_first_at_least
    monkeypatch.setattr(_files, "h5_first_at_least", lambda *a: bisections.append(a[1]) or plain(*a))

    def stale(f):
        f["ms_to_idx"][...] = f["ms_to_idx"][:] // 2

    def absent(f):
        del f["ms_to_idx"]

    for change, used in ((lambda f: None, False), (stale, True), (absent, True)):
        path = _edit(tmp_path / "ix.h5", synthetic_path, change)
        bisections.clear()
        with jaxdeblur.open_recording(path) as rec:
            for f, ref in zip(rec.iter_frames(margin=0.002), reference, strict=True):
                same_events(f.events, ref)
        assert (len(bisections) > 0) == used, (change, len(bisections))


def test_frames_is_a_sequence_of_frames(synthetic, synthetic_path):
    s = synthetic
    images = s["images"][s["order"]] / np.float32(65535)
    begin, end, stamps = (s[k][s["order"]] for k in ("begin", "end", "stamps"))
    _, fr = jio.read_recording(synthetic_path)
    assert len(fr) == 6
    assert jaxdeblur.Frame._fields == ("image", "t_begin", "t_end", "timestamp")
    seen = list(fr)
    assert len(seen) == 6 and all(isinstance(f, jaxdeblur.Frame) for f in seen)
    for k in range(-6, 6):
        f = fr[k]
        np.testing.assert_array_equal(f.image, images[k])
        assert (f.t_begin, f.t_end, f.timestamp) == (begin[k], end[k], stamps[k])
        assert type(f.t_begin) is float
        np.testing.assert_array_equal(seen[k].image, images[k])
        assert seen[k][1:] == f[1:]
    assert fr[np.int64(2)].t_begin == begin[2]
    sub = fr[1:5:2]
    assert isinstance(sub, jaxdeblur.Frames) and len(sub) == 2 and sub.sensor_size == fr.sensor_size
    np.testing.assert_array_equal(sub.images, images[1:5:2])
    np.testing.assert_array_equal(sub.exposure_end, end[1:5:2])
    assert [f.timestamp for f in fr[::-1]] == list(stamps[::-1])
    assert len(fr[6:]) == 0 and list(fr[6:]) == []
    for bad in (6, -7):
        with pytest.raises(IndexError, match=f"frame index {bad} out of range for 6 frames"):
            fr[bad]
    with pytest.raises(TypeError, match="integers or slices"):
        fr[1.0]
