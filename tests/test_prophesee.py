"""Prophesee RAW (EVT 2.0, 2.1, 3.0) and DAT: round trips through spec-based encoders, time
slices, chunk boundaries, trigger edges, the reference reader, errors, and trigger-paired
frames deblurred through the CLI."""

import json

import numpy as np
import pytest

import jaxdeblur
from jaxdeblur import InputError, _prophesee
from jaxdeblur import io as jio
from jaxdeblur.cli import main

from helpers import prophesee as hp

W, H = 96, 72
TRIGGERS = (np.array([1_000, 2_000, 3_000_000, 30_000_000]), np.array([0, 0, 1, 0]), np.array([1, 0, 1, 0]))


@pytest.fixture(scope="module")
def events_us():
    """20030 events over 40 s (so EVT 3.0's 24-bit time high wraps twice), with a row of 30
    adjacent pixels at one time (vectors of 12 and 8 in EVT 3.0, a 32-pixel group in EVT 2.1)."""
    rng = np.random.default_rng(0)
    n = 20_000
    x = np.concatenate([rng.integers(0, W, n), np.arange(30)])
    y = np.concatenate([rng.integers(0, H, n), np.full(30, 5)])
    t = np.concatenate([5_000 + np.sort(rng.integers(0, 40_000_000, n)), np.full(30, 777)])
    p = np.concatenate([rng.integers(0, 2, n), np.ones(30, int)])
    return hp.canonical(x, y, t, p)


def _write(tmp_path, encoding, ev, name="rec", **kw):
    if encoding == "dat":
        path = tmp_path / f"{name}.dat"
        path.write_bytes(hp.encode_dat(*ev, (W, H)))
        return path
    path = tmp_path / f"{name}.raw"
    legacy = encoding == "evt21_legacy"
    enc = hp.ENCODERS["evt21" if legacy else encoding]
    path.write_bytes(enc(*ev, (W, H), triggers=TRIGGERS, **({"legacy": True} if legacy else {}), **kw))
    return path


FORMATS = ["evt2", "evt21", "evt21_legacy", "evt3", "dat"]


@pytest.mark.parametrize("encoding", FORMATS)
def test_round_trip_and_slice(tmp_path, events_us, encoding):
    x, y, t, p = events_us
    path = _write(tmp_path, encoding, events_us)
    ev = jio.read_events(path)
    assert ev.sensor_size == (W, H)
    np.testing.assert_array_equal(ev.x, x)
    np.testing.assert_array_equal(ev.y, y)
    np.testing.assert_array_equal(ev.t, t / 1e6)
    np.testing.assert_array_equal(ev.p, np.where(p > 0, 1, -1))
    assert jio.stored_time_unit(path) == "us"
    # a time slice, cut exactly in seconds
    part = jio.read_events(path, t_range=(1.25, 20.5))
    keep = (t / 1e6 >= 1.25) & (t / 1e6 < 20.5)
    assert 0 < len(part) < len(ev)
    np.testing.assert_array_equal(part.t, t[keep] / 1e6)
    np.testing.assert_array_equal(part.x, x[keep])


@pytest.mark.parametrize("encoding", ["evt2", "evt21", "evt3", "dat"])
def test_small_chunks_checkpoints_and_iteration(tmp_path, events_us, encoding, monkeypatch):
    """Chunks of 64 bytes cut through every state (time high, y, vector base): the same
    events; a slice after a first scan resumes from a checkpoint past the file's start."""
    monkeypatch.setattr(_prophesee, "CHUNK_BYTES", 64)
    x, y, t, p = events_us
    path = _write(tmp_path, encoding, events_us)
    chunks = list(jio.iter_events(path))
    assert len(chunks) > 100
    np.testing.assert_array_equal(np.concatenate([c.x for c in chunks]), x)
    np.testing.assert_array_equal(np.concatenate([c.t for c in chunks]), t / 1e6)
    pf = _prophesee.open_file(path, "dat" if encoding == "dat" else "raw")
    whole = pf.read()
    np.testing.assert_array_equal(whole.y, y)
    if encoding != "dat":
        keep = (t >= 30e6) & (t < 31e6)
        part = pf.read((30e6, 31e6))
        np.testing.assert_array_equal(part.t, t[keep])
        np.testing.assert_array_equal(part.x, x[keep])
        offsets = [cp.offset for cp in pf.checkpoints if cp.t_max_before < 30e6]
        assert offsets[-1] > pf.header.data_offset + 0.5 * (path.stat().st_size - pf.header.data_offset)


@pytest.mark.parametrize("encoding", ["evt2", "evt21", "evt21_legacy"])
def test_first_slice_bisects(tmp_path, events_us, encoding, monkeypatch):
    """EVT 2.x: a slice of a fresh file starts at the TIME_HIGH word found by bisection (a few
    words read at a time here); the slice is exact, whatever the bounds' place in a 64 us period."""
    monkeypatch.setattr(_prophesee, "SEEK_BLOCK", 3)
    monkeypatch.setattr(_prophesee, "CHUNK_BYTES", 256)  # a scan from the start would record ~300 checkpoints
    x, y, t, p = events_us
    path = _write(tmp_path, encoding, events_us)
    for t0 in (t[5000], t[5000] + 1, (t[9000] >> 6) << 6, 39_000_000):
        pf = _prophesee.open_file(path, "raw")
        part = pf.read((t0, t0 + 700_000))
        keep = (t >= t0) & (t < t0 + 700_000)
        assert keep.sum() > 100
        np.testing.assert_array_equal(part.t, t[keep])
        np.testing.assert_array_equal(part.x, x[keep])
        assert len(pf.checkpoints) == 1  # started at the bisected word, off the checkpoint grid


@pytest.mark.parametrize("encoding", ["evt2", "evt21", "evt3"])
def test_triggers(tmp_path, events_us, encoding):
    path = _write(tmp_path, encoding, events_us)
    t, channel, edge = jaxdeblur.read_triggers(path)
    np.testing.assert_array_equal(t, TRIGGERS[0] / 1e6)
    np.testing.assert_array_equal(channel, TRIGGERS[1])
    np.testing.assert_array_equal(edge, TRIGGERS[2])


def test_dat_has_no_triggers(tmp_path, events_us):
    t, channel, edge = jaxdeblur.read_triggers(_write(tmp_path, "dat", events_us))
    assert t.shape == channel.shape == edge.shape == (0,)


@pytest.mark.parametrize(
    "lines, size",
    [(["evt 3.0", "geometry 96x72"], (W, H)), (["format EVT3;height=72;width=96"], (W, H)),
     (["evt 3.0"], None)],
)
def test_header_forms(tmp_path, events_us, lines, size):
    path = tmp_path / "h.raw"
    path.write_bytes(hp.encode_evt3(*events_us, (W, H), header_lines=lines))
    assert _prophesee.read_header(path, False).sensor_size == size
    ev = jio.read_events(path)
    assert ev.sensor_size == (size or (int(events_us[0].max()) + 1, int(events_us[1].max()) + 1))
    assert len(ev) == len(events_us[0])


@pytest.mark.parametrize("encoding", ["evt2", "evt3", "dat"])
def test_matches_eventcv(tmp_path, events_us, encoding):
    """The reference reader (eventcv) decodes our fixtures to the same events."""
    eventcv = pytest.importorskip("eventcv")
    path = _write(tmp_path, encoding, events_us)
    ref = np.asarray(eventcv.load(str(path)).numpy())
    ours = jio.read_events(path)
    assert ref.shape == (len(ours), 4)
    order = np.lexsort((ref[:, 0], ref[:, 3], ref[:, 1], ref[:, 2]))  # (t, y, p, x) as ours
    ref = ref[order]
    np.testing.assert_array_equal(ref[:, 0], ours.x)
    np.testing.assert_array_equal(ref[:, 1], ours.y)
    np.testing.assert_array_equal(ref[:, 2], np.round(ours.t * 1e6))
    np.testing.assert_array_equal(ref[:, 3] > 0, ours.p > 0)


def test_errors(tmp_path, events_us):
    good = hp.encode_evt3(*events_us, (W, H))
    cases = {
        "unknown.raw": (b"% evt 9.9\n% end\n" + good[-64:], "unknown RAW encoding"),
        "noenc.raw": (b"% geometry 96x72\n% end\n" + good[-64:], "names no encoding"),
        "odd.raw": (good + b"\x01", "not a whole number"),
        "dat.dat": (hp.encode_dat(*events_us, (W, H))[:-3], "not a whole number"),
        "small.raw": (hp.encode_evt3(*events_us, (32, 32)), "outside"),
    }
    for name, (data, message) in cases.items():
        path = tmp_path / name
        path.write_bytes(data)
        with pytest.raises(InputError, match=message) as err:
            jio.read_events(path)
        assert str(path) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(InputError, match="cannot write Prophesee"):
        jio.write_events(tmp_path / "out.raw", jio.read_events(_write(tmp_path, "evt2", events_us)))


# ------------------------------------------------------------------------------------------
# Trigger-paired frames


def _frames(tmp_path, n, shape=(H, W)):
    folder = tmp_path / f"frames{n}"
    folder.mkdir(exist_ok=True)
    for k in range(n):
        jio.write_image(folder / f"f{k:03d}.png", np.full(shape, 0.1 * (k + 1), np.float32))
    return folder


def test_trigger_recording_pairs_frames(tmp_path, events_us, monkeypatch):
    monkeypatch.setattr(_prophesee, "CHUNK_BYTES", 256)
    x, y, t, p = events_us
    # channel 2: three exposures; channel 1 carries unrelated edges
    trig = (np.array([1_000_000, 1_500_000, 5_000_000, 5_040_000, 5_500_000, 9_000_000, 20_000_000]),
            np.array([2, 1, 2, 2, 1, 2, 2]), np.array([1, 1, 0, 1, 0, 0, 1]))
    trig = (np.append(trig[0], 25_000_000), np.append(trig[1], 2), np.append(trig[2], 0))
    path = tmp_path / "rec.raw"
    path.write_bytes(hp.encode_evt3(x, y, t, p, (W, H), triggers=trig))
    folder = _frames(tmp_path, 3)
    with jio.open_trigger_recording(path, folder, 2) as rec:
        assert len(rec) == 3 and rec.sensor_size == (W, H) and rec.frame_shape == (H, W)
        np.testing.assert_array_equal(rec.exposures, [[1.0, 5.0], [5.04, 9.0], [20.0, 25.0]])
        assert rec.n_events == len(t)
        frames = list(rec.iter_frames(margin=0.25))
    for fr, (t0, t1) in zip(frames, rec.exposures):
        keep = (t / 1e6 >= t0 - 0.25) & (t / 1e6 < t1 + 0.25)
        np.testing.assert_array_equal(fr.events.t, t[keep] / 1e6)
        np.testing.assert_array_equal(fr.events.x, x[keep])
    np.testing.assert_allclose([fr.image.mean() for fr in frames], [0.1, 0.2, 0.3], atol=1 / 255)
    # inverted: falling edges begin; channel 2 then starts with an unpaired rising edge
    with pytest.raises(InputError, match="unpaired trigger edge on channel 2 at 1.000000 s"):
        jio.open_trigger_recording(path, folder, 2, invert=True)
    with jio.open_trigger_recording(path, _frames(tmp_path, 1), 1) as rec:
        np.testing.assert_array_equal(rec.exposures, [[1.5, 5.5]])
    # channel 0 of the common fixture: a pair, then a falling edge with no rising one
    with pytest.raises(InputError, match="unpaired trigger edge on channel 0 at 30.000000 s: a falling edge"):
        jio.open_trigger_recording(_write(tmp_path, "evt2", events_us, name="other"), folder, 0)
    with pytest.raises(InputError, match="no trigger edges on channel 5 .channels with edges: 1, 2."):
        jio.open_trigger_recording(path, folder, 5)
    with pytest.raises(InputError, match="3 exposures on trigger channel 2 but 4 frame files"):
        jio.open_trigger_recording(path, _frames(tmp_path, 4), 2)


def test_cli_deblurs_trigger_paired_frames(tmp_path):
    """`deblur --recording x.raw --frames DIR --trigger-channel 0` on a simulated moving scene:
    the frame is written, the report gives its exposure, and the output is closer to the truth."""
    sim = jaxdeblur.simulate("camera", "circle", sensor_size=(W, H), t_begin=0.5, exposure=0.04,
                             blur_length=24.0, seed=0)
    ev = sim.events
    t_us = np.round(ev.t * 1e6).astype(np.int64)
    x, y, t_us, p = hp.canonical(ev.x, ev.y, t_us, (ev.p > 0).astype(int))
    begin, end = round(sim.t_begin * 1e6), round(sim.t_end * 1e6)
    trig = (np.array([begin - 300, begin, end]), np.array([1, 0, 0]), np.array([1, 1, 0]))
    path = tmp_path / "events.raw"
    path.write_bytes(hp.encode_evt3(x, y, t_us, p, (W, H), triggers=trig))
    folder = tmp_path / "frames"
    folder.mkdir()
    jio.write_image(folder / "frame_0.png", sim.blurred)
    out = tmp_path / "out"
    code = main(["deblur", "--recording", str(path), "--frames", str(folder), "--trigger-channel", "0",
                 "--out-dir", str(out)])
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    assert report["recording"] == str(path)
    (entry,) = report["frames"]
    assert entry["exposure_s"] == [begin / 1e6, end / 1e6]
    assert entry["output"] == "frame_00000.png" and (out / entry["output"]).is_file()
    restored, _ = jio.read_image(out / entry["output"])
    blurred, _ = jio.read_image(folder / "frame_0.png")
    gain = jaxdeblur.psnr(restored, sim.sharp) - jaxdeblur.psnr(blurred, sim.sharp)
    assert gain > 5.0, gain  # measured +9.9 dB with jaxdeblur.deblur on the same scene


def test_cli_trigger_flag_errors(tmp_path, capsys):
    assert main(["deblur", "--frames", str(tmp_path), "--trigger-channel", "0", "--out-dir", str(tmp_path)]) == 2
    assert "need --recording" in capsys.readouterr().err
    assert main(["deblur", "--recording", "x.raw", "--frames", str(tmp_path), "--out-dir", str(tmp_path)]) == 2
    assert "go together" in capsys.readouterr().err
