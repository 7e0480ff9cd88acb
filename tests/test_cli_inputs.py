"""Bad input through the command line: exit code 2, one line naming the file, nothing written."""

import numpy as np
import pytest

from jaxdeblur import Events, InputError, deblur, read_events, stored_sensor_size, write_events, write_image
from jaxdeblur._files import sensor_for_frame
from jaxdeblur.cli import main
from helpers.calibration import write_dv_calibration


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli_inputs")
    rng = np.random.default_rng(0)
    n = 2000
    ev = Events(rng.integers(0, 32, n), rng.integers(0, 24, n), np.sort(rng.uniform(1.0, 2.0, n)),
                rng.integers(0, 2, n), sensor_size=(32, 24))
    write_events(d / "ev.npz", ev)
    (d / "bad.txt").write_text("0.1 1 2 1\n0.2 3 4\n")
    (d / "ev.xyz").write_text("nothing")
    (d / "trunc.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 20)
    np.savez(d / "notfield.npz", kernels=np.ones((3, 3)))
    from jaxdeblur import KernelField
    from jaxdeblur._field import region_centres

    KernelField(np.full((2, 2, 3, 3), 1 / 9, np.float32), region_centres((30, 20), (2, 2)), (30, 20)).save(d / "field.npz")
    write_image(d / "frame.png", np.full((24, 32), 0.5, np.float32))
    write_dv_calibration(d / "davis346.json", (250.0, 250.0, 172.5, 129.5), (346, 260))
    return d


def run(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err
    return code, err


@pytest.mark.parametrize(
    "argv, where, message",
    [
        (["kernel", "--events", "{d}/missing.npz", "--exposure", "1", "2", "--out", "{d}/k.npy"],
         "missing.npz", "no such file"),
        (["kernel", "--events", "{d}/ev.xyz", "--exposure", "1", "2", "--out", "{d}/k.npy"],
         "ev.xyz", "unknown"),
        (["kernel", "--events", "{d}/bad.txt", "--exposure", "0", "1", "--out", "{d}/k.npy"],
         "bad.txt", "line 2"),
        (["kernel", "--events", "{d}/trunc.h5", "--exposure", "0", "1", "--out", "{d}/k.npy"],
         "trunc.h5", "cannot read"),
        (["kernel", "--events", "{d}/ev.npz", "--exposure", "2", "1", "--out", "{d}/k.npy"],
         "--exposure", "must be after"),
        (["kernel", "--events", "{d}/ev.npz", "--out", "{d}/k.npy"], "kernel", "missing required option(s) --exposure"),
        (["deconvolve", "--frame", "{d}/missing.png", "--kernel", "{d}/k.npy", "--out", "{d}/o.png"],
         "missing.png", "no such file"),
        (["deconvolve", "--frame", "{d}/frame.png", "--kernel", "{d}/notfield.npz", "--out", "{d}/o.png"],
         "notfield.npz", "not a kernel field"),
        (["deconvolve", "--frame", "{d}/frame.png", "--kernel", "{d}/field.npz", "--out", "{d}/o.png"],
         "field.npz", "30x20 frame"),
        (["kernel", "--events", "{d}/ev.npz", "--exposure", "1", "2", "--out", "{d}/k.npy",
          "--intrinsics", "1", "1", "1", "1"], "--intrinsics", "--motion rotation"),
        (["kernel", "--events", "{d}/ev.npz", "--exposure", "1", "2", "--out", "{d}/k.npy",
          "--motion", "rotation", "--intrinsics", "0", "1", "1", "1"], "intrinsics", "fx, fy > 0"),
        (["kernel", "--events", "{d}/ev.npz", "--exposure", "1", "2", "--out", "{d}/k.npy",
          "--field-out", "{d}/f.npz"], "--field-out", "needs --motion"),
        (["kernel", "--events", "{d}/ev.npz", "--exposure", "1", "2", "--out", "{d}/k.npy",
          "--motion", "rotation", "--calibration", "{d}/missing.json"], "missing.json", "no such calibration file"),
        (["kernel", "--events", "{d}/ev.npz", "--exposure", "1", "2", "--out", "{d}/k.npy",
          "--motion", "rotation", "--calibration", "{d}/bad.txt"], "bad.txt", "not a dv calibration file"),
        (["kernel", "--events", "{d}/ev.npz", "--exposure", "1", "2", "--out", "{d}/k.npy",
          "--calibration", "{d}/davis346.json"], "--calibration", "--motion rotation"),
        (["kernel", "--events", "{d}/ev.npz", "--exposure", "1", "2", "--out", "{d}/k.npy", "--motion", "auto",
          "--calibration", "{d}/davis346.json", "--intrinsics", "1", "1", "1", "1"], "--intrinsics", "not both"),
        (["kernel", "--events", "{d}/ev.npz", "--exposure", "1", "2", "--out", "{d}/k.npy",
          "--motion", "rotation", "--calibration", "{d}/davis346.json"], "davis346.json", "346x260 sensor"),
        (["deblur", "--events", "{d}/ev.npz", "--frame", "{d}/frame.png", "--exposure", "1", "2", "--out",
          "{d}/o.png", "--deconv", "wiener", "--edge-prior", "1"], "--edge-prior", "--deconv wiener"),
        (["deblur", "--events", "{d}/ev.npz", "--frame", "{d}/frame.png", "--exposure", "1", "2", "--out",
          "{d}/o.png", "--edge-prior", "-1"], "--edge-prior", "finite strength >= 0"),
        (["deblur", "--events", "{d}/ev.npz", "--frame", "{d}/frame.png", "--exposure", "1", "2", "--out",
          "{d}/o.png", "--length-uncertainty", "-0.1"], "--length-uncertainty", "finite fraction >= 0"),
        (["deblur", "--events", "{d}/ev.npz", "--frame", "{d}/frame.png", "--exposure", "1", "2", "--out",
          "{d}/o.png", "--deconv", "wiener", "--kernel-uncertainty", "events"], "--kernel-uncertainty", "--deconv wiener"),
    ],
)
def test_bad_input_exits_2_with_one_line_naming_the_file(files, capsys, argv, where, message):
    argv = [a.format(d=files) for a in argv]
    code, err = run(capsys, argv)
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert where in err and message in err.lower()
    assert not (files / "k.npy").exists() and not (files / "o.png").exists()


# ------------------------------------------------------------------------------------------
# Sensor size for event files that store none


@pytest.fixture(scope="module")
def unsized(tmp_path_factory):
    """A DSEC HDF5 file of a 346x260 sensor whose events never reach the last 8 columns (so
    the file's largest coordinates give 338x260), with no width/height attributes; the same
    events with the attributes saying 338x260; a 346x260 and a 320x240 frame."""
    import h5py

    d = tmp_path_factory.mktemp("unsized")
    rng = np.random.default_rng(3)
    n = 5000
    x = np.concatenate([rng.integers(0, 338, n), [337]])
    y = np.concatenate([rng.integers(0, 260, n), [259]])
    t = np.sort(np.concatenate([rng.integers(0, 30_000, n), [15_500]])) / 1e6  # on the us grid
    ev = Events(x, y, t, rng.integers(0, 2, n + 1), sensor_size=(346, 260))
    write_events(d / "events.h5", ev)
    write_events(d / "stated.h5", ev)
    with h5py.File(d / "events.h5", "a") as f:
        del f.attrs["width"], f.attrs["height"]
    with h5py.File(d / "stated.h5", "a") as f:
        f.attrs["width"] = 338
    write_image(d / "frame.png", np.full((260, 346), 0.5, np.float32))
    write_image(d / "small.png", np.full((240, 320), 0.5, np.float32))
    return d, ev


def _deblur_argv(d, frame="frame.png", events="events.h5", extra=()):
    # --exposure in the file's unit (us); the events span 0..30 ms, the exposure 10..20 ms
    return ["deblur", "--events", f"{d}/{events}", "--frame", f"{d}/{frame}", "--exposure", "10000", "20000",
            "--out", f"{d}/out.png", *extra]


@pytest.fixture
def captured(monkeypatch):
    """Replace the estimator stages with recorders: the CLI's handling of the inputs is under
    test, not the deblurring."""
    import types

    from jaxdeblur import _estimate, pipeline

    seen = {}

    def fake_deblur(events, frame, t_begin, t_end, *, config):
        seen["events"] = events
        return pipeline.DeblurResult(np.asarray(frame), None, None, "no_motion", {})

    def fake_estimate(events, t0, t1, *, config, min_length=None):
        seen["events"] = events
        return types.SimpleNamespace(kernel=np.ones((1, 1), np.float32), motion=False, result_names=[])

    monkeypatch.setattr(pipeline, "deblur", fake_deblur)
    monkeypatch.setattr(_estimate, "estimate_kernel", fake_estimate)
    return seen


def test_deblur_takes_the_frame_size_when_the_file_stores_none(unsized, captured, capsys):
    d, ev = unsized
    assert stored_sensor_size(d / "events.h5") is None
    assert read_events(d / "events.h5").sensor_size == (338, 260)  # what the file alone gives
    code, err = run(capsys, _deblur_argv(d))
    assert code == 0, err
    assert err == ("jaxdeblur deblur: " + f"{d}/events.h5 stores no sensor size; inferred 338x260 from the "
                   "largest event coordinates; using the frame's 346x260 (every event fits inside it; "
                   "--sensor-size W H to override)\n")
    got = captured["events"]
    assert got.sensor_size == (346, 260)
    want = ev.time_slice(0.0, 0.03)  # the CLI reads the exposure and one exposure either side
    assert len(want) == len(ev)
    for name in ("x", "y", "t", "p"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name))


def test_deblur_and_kernel_accept_sensor_size(unsized, captured, capsys):
    d, _ = unsized
    code, err = run(capsys, _deblur_argv(d, extra=["--sensor-size", "346", "260"]))
    assert code == 0 and err == ""
    assert captured["events"].sensor_size == (346, 260)
    code, err = run(capsys, ["kernel", "--events", f"{d}/events.h5", "--exposure", "10000", "20000",
                             "--out", f"{d}/k.npy", "--sensor-size", "400", "300"])
    assert code == 0 and err == ""
    assert captured["events"].sensor_size == (400, 300)
    np.testing.assert_array_equal(np.load(d / "k.npy"), np.ones((1, 1), np.float32))


@pytest.mark.parametrize(
    "frame, events, extra, message",
    [
        # events beyond the frame: the size cannot be the frame's; the message says what was inferred
        ("small.png", "events.h5", (),
         "small.png: {d}/events.h5 stores no sensor size; inferred 338x260 from the largest event "
         "coordinates; the frame is 320x240: pass --frame-scale if the frame camera differs"),
        # a file that states its size keeps the existing refusal
        ("frame.png", "stated.h5", (),
         "frame.png: frame is 346x260 but the event sensor is 338x260 at frame scale 1 "
         "(pass --frame-scale / frame_scale for a separate frame camera)"),
        ("frame.png", "events.h5", ("--sensor-size", "300", "200"),
         "events.h5: 1599 events lie outside the 300x200 sensor"),
        ("frame.png", "events.h5", ("--sensor-size", "0", "200"),
         "events.h5: sensor_size must be (width, height), two positive whole px, got (0, 200)"),
    ],
)
def test_sensor_size_refusals(unsized, captured, capsys, frame, events, extra, message):
    d, _ = unsized
    code, err = run(capsys, _deblur_argv(d, frame, events, extra))
    assert code == 2 and err.count("\n") == 1
    assert message.format(d=d) in err, err
    assert "events" not in captured


def test_sensor_size_with_a_recording_is_refused(unsized, capsys):
    d, _ = unsized
    code, err = run(capsys, ["deblur", "--recording", f"{d}/events.h5", "--out-dir", f"{d}/o",
                             "--sensor-size", "346", "260"])
    assert code == 2 and "--sensor-size applies to --events" in err


def test_sensor_size_api(unsized, tmp_path):
    d, ev = unsized
    assert read_events(d / "events.h5", sensor_size=(346, 260)).sensor_size == (346, 260)
    assert read_events(d / "events.h5", sensor_size=np.array([346, 260])).sensor_size == (346, 260)
    for bad in ((346,), (346, 260, 3), (346.5, 260), (-1, 260), "346x260"):
        with pytest.raises(InputError, match=r"events\.h5: sensor_size must be \(width, height\)"):
            read_events(d / "events.h5", sensor_size=bad)
    assert stored_sensor_size(d / "stated.h5") == (338, 260)
    # every format: what it states, or None
    write_events(tmp_path / "e.txt", ev)
    write_events(tmp_path / "e.npz", ev)
    assert stored_sensor_size(tmp_path / "e.txt") == stored_sensor_size(tmp_path / "e.npz") == (346, 260)
    (tmp_path / "bare.txt").write_text("# t x y p\n0.1 3 4 1\n# sensor_size 9 9\n")
    assert stored_sensor_size(tmp_path / "bare.txt") is None
    assert read_events(tmp_path / "bare.txt").sensor_size == (4, 5)
    np.savez(tmp_path / "bare.npz", x=ev.x, y=ev.y, t=ev.t, p=ev.p)
    assert stored_sensor_size(tmp_path / "bare.npz") is None
    # deblur(): a sensor exactly the events' extent, smaller than the frame, is named as such
    events = read_events(d / "events.h5")
    with pytest.raises(InputError) as info:
        deblur(events, np.full((260, 346), 0.5, np.float32), 0.01, 0.02)
    assert str(info.value) == (
        "frame is 346x260 but the event sensor is 338x260 at frame scale 1; it equals the largest "
        "event coordinates + 1, as read for a file that stores no sensor size: for a 346x260 event "
        "sensor pass --sensor-size 346 260 / read_events(..., sensor_size=(346, 260)), or "
        "--frame-scale / frame_scale for a separate frame camera")
    assert sensor_for_frame(events, (260, 346), 1.0) == (346, 260)
    assert sensor_for_frame(events, (520, 692), 2.0) == (346, 260)
    assert sensor_for_frame(events, (240, 320), 1.0) is None
    assert sensor_for_frame(events, (261, 347), 2.0) is None  # not a whole number of event px
