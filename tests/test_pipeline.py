"""End to end: `deblur`, the `jaxdeblur deblur` / `kernel` / `deconvolve` commands, recordings."""

import json

import numpy as np
import pytest

from jaxdeblur import DeblurConfig, Events, deblur, psnr, read_image, simulate, write_events
from jaxdeblur.cli import main
from jaxdeblur.io import ImageInfo, write_image
from helpers.scenes import moving_sequence, write_moving_recording


@pytest.fixture(scope="module")
def scene():
    return simulate("camera", "spiral", blur_length=40.0, seed=3)


@pytest.fixture(scope="module")
def result(scene):
    return deblur(scene.events, scene.blurred, scene.t_begin, scene.t_end)


def test_deblur_recovers_the_sharp_frame(scene, result):
    assert result.status == "deblurred"
    assert result.image.shape == scene.blurred.shape and result.image.dtype == np.float32
    gain = psnr(scene.sharp, result.image) - psnr(scene.sharp, scene.blurred)
    assert gain > 8.0, f"gain over the input {gain:.2f} dB"
    assert result.kernel.sum() == pytest.approx(1.0, abs=1e-5) and result.kernel.min() >= 0
    assert {"deconvolve", "kernel_solve"} <= set(result.timings)


def test_time_offset_moves_the_exposure_onto_the_event_clock(scene, result):
    shifted = Events(scene.events.x, scene.events.y, scene.events.t - 5.0, scene.events.p, scene.events.sensor_size)
    again = deblur(shifted, scene.blurred, scene.t_begin, scene.t_end, config=DeblurConfig(time_offset=5.0))
    np.testing.assert_allclose(again.kernel_estimate.window_times + 5.0, result.kernel_estimate.window_times, atol=1e-9)
    # float64 rounding of the shifted times can move an event across a window boundary, so the
    # solves agree to solver precision rather than bit for bit
    np.testing.assert_allclose(again.kernel_estimate.velocities, result.kernel_estimate.velocities, rtol=2e-2, atol=5.0)


def test_frame_scale_resamples_the_kernel(scene, result):
    big = np.kron(scene.blurred, np.ones((2, 2), np.float32))
    est = result.kernel_estimate
    from jaxdeblur import rasterise_kernel

    scaled = rasterise_kernel(est.trajectory.displacements * 2.0)
    out = deblur(scene.events, big, scene.t_begin, scene.t_end,
                 config=DeblurConfig(frame_scale=2.0, deconv="wiener"))
    assert out.image.shape == big.shape
    np.testing.assert_allclose(out.kernel, scaled, atol=1e-6)

    def spread(k):
        r, c = np.mgrid[: k.shape[0], : k.shape[1]]
        return np.sqrt(np.sum(k * ((r - (k * r).sum()) ** 2 + (c - (k * c).sum()) ** 2)))

    assert spread(out.kernel) == pytest.approx(2.0 * spread(result.kernel), rel=0.03)


def test_a_user_method_runs_through_deblur(scene, result):
    """`DeblurConfig(deconv=...)` takes any `AbstractDeconvolver`: one that returns its input
    gives the frame back with the estimated kernel, and the report names it."""
    from jaxdeblur import AbstractDeconvolver
    from jaxdeblur.pipeline import report

    class Identity(AbstractDeconvolver):
        name = "identity"

        def solve(self, image, kernel):
            return image

    config = DeblurConfig(deconv=Identity())
    out = deblur(scene.events, scene.blurred, scene.t_begin, scene.t_end, config=config)
    assert out.status == "deblurred"
    np.testing.assert_array_equal(out.image, scene.blurred.astype(np.float32))
    np.testing.assert_array_equal(out.kernel, result.kernel)
    rep = report(out, t_begin=scene.t_begin, t_end=scene.t_end, config=config, inputs={})
    assert rep["parameters"]["deconv"] == "identity"
    assert report(result, t_begin=scene.t_begin, t_end=scene.t_end, config=DeblurConfig(),
                  inputs={})["parameters"]["deconv"] == "cho"


def test_deblur_with_the_edge_prior_deconvolves_with_the_events_edge_map(scene, result):
    """`Cho(edge_prior=b)` in `deblur`: the same estimate, then `deconvolve(..., edges=)` with the
    events' edge map along the estimated trajectory (`deblur_batch`: tests/test_batch.py)."""
    from jaxdeblur import Cho, deconvolve, event_edge_map
    from jaxdeblur.pipeline import report

    config = DeblurConfig(deconv=Cho(edge_prior=1.0))
    out = deblur(scene.events, scene.blurred, scene.t_begin, scene.t_end, config=config)
    np.testing.assert_array_equal(out.kernel, result.kernel)

    def expected(res):
        traj = res.kernel_estimate.trajectory
        edges = event_edge_map(scene.events, traj.times, traj.displacements, scene.t_begin, scene.t_end)
        return np.asarray(deconvolve(scene.blurred, res.kernel, method=Cho(edge_prior=1.0), edges=edges))

    np.testing.assert_array_equal(out.image, expected(out))
    assert psnr(scene.sharp, out.image) > psnr(scene.sharp, result.image)  # measured 34.74 against 33.93 dB
    params = report(out, t_begin=scene.t_begin, t_end=scene.t_end, config=config, inputs={})["parameters"]
    assert params["edge_prior"] == 1.0 and params["edge_prior_applied"] is True
    params = report(result, t_begin=scene.t_begin, t_end=scene.t_end, config=DeblurConfig(), inputs={})["parameters"]
    assert params["edge_prior"] == 0.0 and params["edge_prior_applied"] is False


def test_deblur_removes_column_offsets_when_asked(scene):
    """`DeblurConfig(column_noise="remove")`: the frame's column offsets, read off the frame,
    are subtracted before deconvolution; on a frame through the APS model that pays."""
    from jaxdeblur import ApsNoise, InputError, deconvolve, estimate_column_offsets, remove_column_offsets
    from jaxdeblur.pipeline import report

    model, rng = ApsNoise(), np.random.default_rng(0)
    frame = model.apply(scene.blurred.astype(np.float64), model.fixed_pattern(scene.blurred.shape, rng), rng)
    frame = frame.astype(np.float32)
    config = DeblurConfig(column_noise="remove")
    plain = deblur(scene.events, frame, scene.t_begin, scene.t_end)
    removed = deblur(scene.events, frame, scene.t_begin, scene.t_end, config=config)
    expected = deconvolve(remove_column_offsets(frame, estimate_column_offsets(frame)), removed.kernel)
    np.testing.assert_array_equal(removed.image, np.asarray(expected))
    assert psnr(scene.sharp, removed.image) > psnr(scene.sharp, plain.image) + 0.4  # measured 28.60 against 27.90 dB
    rep = report(removed, t_begin=scene.t_begin, t_end=scene.t_end, config=config, inputs={})
    assert rep["parameters"]["column_noise"] == "remove"
    with pytest.raises(InputError, match="column noise"):
        DeblurConfig(column_noise="yes")


def test_deblur_with_kernel_uncertainty_deconvolves_with_the_kernels_draws(scene, result):
    """`DeblurConfig(kernel_uncertainty="events", length_uncertainty=f)`: the same estimate, its
    split-half and length-prior draws, and Cho with them (`deconvolve(..., kernel_samples=)`);
    the report carries the uncertainty (`deblur_batch`: tests/test_batch.py)."""
    from jaxdeblur import InputError, deconvolve
    from jaxdeblur.pipeline import report

    config = DeblurConfig(kernel_uncertainty="events", length_uncertainty=0.05)
    out = deblur(scene.events, scene.blurred, scene.t_begin, scene.t_end, config=config)
    unc = out.uncertainty
    np.testing.assert_array_equal(unc.trajectory, result.kernel_estimate.trajectory.displacements)
    assert unc.splits == ("left/right", "top/bottom") and unc.n_draws == 20 and unc.length_fraction == 0.05
    # the halves of a uniform blur agree (a rolling camera's disagree: 1.34 px on tests/test_field.py's
    # roll scene, measured once; not a test, for the suite's time)
    assert np.sqrt(np.trace(unc.split_half)) < 0.3  # measured 0.08 px
    mean, draws = unc.kernels()
    np.testing.assert_array_equal(out.kernel, mean)
    np.testing.assert_array_equal(out.image, np.asarray(deconvolve(scene.blurred, mean, kernel_samples=draws)))
    assert "uncertainty" in out.timings
    rep = report(out, t_begin=scene.t_begin, t_end=scene.t_end, config=config, inputs={})
    assert rep["parameters"]["kernel_uncertainty"] == "events" and rep["parameters"]["length_uncertainty"] == 0.05
    assert rep["kernel_uncertainty"]["rms_px"] == pytest.approx(unc.rms_px) and rep["kernel_uncertainty"]["draws"] == 20
    assert "kernel_uncertainty" not in report(result, t_begin=scene.t_begin, t_end=scene.t_end,
                                              config=DeblurConfig(), inputs={})
    with pytest.raises(InputError, match="kernel uncertainty"):
        DeblurConfig(kernel_uncertainty="yes")
    with pytest.raises(InputError, match="length uncertainty"):
        DeblurConfig(length_uncertainty=float("nan"))
    with pytest.raises(InputError, match="Cho's data term"):
        DeblurConfig(length_uncertainty=0.1, deconv="wiener")


@pytest.fixture(scope="module")
def scene_files(scene, tmp_path_factory):
    d = tmp_path_factory.mktemp("e2e")
    write_events(d / "events.h5", scene.events)  # DSEC layout: microseconds
    write_image(d / "blurred.png", scene.blurred, like=ImageInfo(16, 1))
    return d


def test_cli_deblur_writes_image_kernel_report_and_figure(scene, scene_files, capsys):
    d = scene_files
    t0, t1 = scene.t_begin * 1e6, scene.t_end * 1e6
    code = main(["deblur", "--events", str(d / "events.h5"), "--frame", str(d / "blurred.png"),
                 "--exposure", str(t0), str(t1), "--out", str(d / "out.png"), "--kernel-out", str(d / "k.npy"),
                 "--report", str(d / "r.json"), "--figure", str(d / "f.png"), "--deconv", "wiener"])
    assert code == 0, capsys.readouterr().err
    out, info = read_image(d / "out.png")
    assert info.bit_depth == 16 and out.shape == scene.blurred.shape
    assert psnr(scene.sharp, out) > psnr(scene.sharp, scene.blurred) + 5.0
    k = np.load(d / "k.npy")
    assert k.dtype == np.float32 and k.shape[0] % 2 == 1 and k.sum() == pytest.approx(1.0, abs=1e-5)
    report = json.loads((d / "r.json").read_text())
    assert report["status"] == "deblurred" and report["inputs"]["time_unit"] == "us"
    assert len(report["kernel"]["velocities_px_per_s"]) == report["parameters"]["n_windows"]
    assert len(report["kernel"]["result"]) == report["parameters"]["n_windows"]
    assert {"times_s", "displacements_px"} <= set(report["trajectory"]) and "jax" in report["versions"]
    assert (d / "f.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    "exposure, message",
    [((1e6, 2e6), "outside the events' time range"), ((40000.0, 40000.0), "must be after")],
)
def test_cli_refuses_a_bad_exposure(scene_files, capsys, exposure, message):
    d = scene_files
    code = main(["kernel", "--events", str(d / "events.h5"), "--exposure", *map(str, exposure),
                 "--out", str(d / "bad_k.npy")])
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.count("\n") == 1
    assert not (d / "bad_k.npy").exists()


def test_cli_refuses_a_frame_of_another_size(scene_files, capsys):
    d = scene_files
    write_image(d / "small.png", np.zeros((100, 100), np.float32), like=ImageInfo(8, 1))
    code = main(["deblur", "--events", str(d / "events.h5"), "--frame", str(d / "small.png"),
                 "--exposure", "0", "40000", "--out", str(d / "never.png")])
    err = capsys.readouterr().err
    assert code == 2 and "small.png" in err and "frame-scale" in err
    assert not (d / "never.png").exists()


@pytest.mark.parametrize(
    "kernel, message",
    [(np.zeros((3, 3)), "positive sum"), (-np.ones((3, 3)), "non-negative"), (np.ones(3), "2-d"),
     (np.ones((0, 0)), "empty")],
)
def test_cli_deconvolve_refuses_a_bad_kernel(scene_files, capsys, kernel, message):
    d = scene_files
    np.save(d / "bad.npy", kernel)
    code = main(["deconvolve", "--frame", str(d / "blurred.png"), "--kernel", str(d / "bad.npy"),
                 "--out", str(d / "never.png")])
    err = capsys.readouterr().err
    assert code == 2 and "bad.npy" in err and message in err.lower()
    assert not (d / "never.png").exists()


def test_still_camera_recording_passes_frames_through(shared_data, tmp_path, capsys):
    from jaxdeblur import read_frames

    rec = shared_data / "davis346_lab_static.aedat4"
    assert main(["deblur", "--recording", str(rec), "--out-dir", str(tmp_path)]) == 0
    assert "no measurable motion" in capsys.readouterr().out
    report = json.loads((tmp_path / "report.json").read_text())
    frames = read_frames(rec)
    assert len(report["frames"]) == len(frames)
    for entry, original in zip(report["frames"], frames.images):
        assert entry["status"] in ("no_motion", "too_few_events")
        out, _ = read_image(tmp_path / entry["output"])
        np.testing.assert_allclose(out, original, atol=1 / 255 / 2)


def test_a_chunk_of_a_recording_deblurs_only_its_frames(shared_data, tmp_path):
    from jaxdeblur import read_frames
    from jaxdeblur.pipeline import deblur_recording

    rec = shared_data / "davis346_lab_static.aedat4"
    entries = deblur_recording(rec, tmp_path, frames=(1, 99), progress=False)
    frames = read_frames(rec)
    assert [e["frame"] for e in entries] == list(range(1, len(frames)))
    report = json.loads((tmp_path / f"report_frames_00001_{len(frames):05d}.json").read_text())
    assert report["frames_range"] == [1, len(frames)] and not (tmp_path / "report.json").exists()
    for entry in entries:
        out, _ = read_image(tmp_path / entry["output"])
        np.testing.assert_allclose(out, frames.images[entry["frame"]], atol=1 / 255 / 2)
    with pytest.raises(ValueError, match="frame range"):
        deblur_recording(rec, tmp_path, frames=(len(frames), len(frames) + 2), progress=False)


@pytest.fixture(scope="module")
def moving_recording(tmp_path_factory):
    """The shared moving scene (tests/helpers/scenes.py) as an HDF5 recording, and its truth.
    Its deblurring with and without fusion through the command line is tested on the same scene
    in AEDAT4 (tests/test_aedat4_write.py)."""
    return moving_sequence(), write_moving_recording(tmp_path_factory.mktemp("rec") / "moving.h5")


def test_streamed_recording_equals_frame_by_frame_deblur(moving_recording, tmp_path):
    from jaxdeblur.pipeline import deblur_recording

    from jaxdeblur import read_events

    seq, path = moving_recording
    entries = deblur_recording(path, tmp_path, progress=False)
    assert [e["status"] for e in entries] == ["deblurred"] * 3
    events = read_events(path)  # the file's whole event stream (times rounded to 1 us)
    for entry, frame in zip(entries, seq.frames):
        # the whole stream against the streamed slice around the exposure: the same windows
        t0, t1 = entry["exposure_s"]
        assert t0 == pytest.approx(frame.t_begin, abs=1e-6) and t1 == pytest.approx(frame.t_end, abs=1e-6)
        ref = deblur(events, frame.blurred, t0, t1)
        assert entry["kernel_size"] == ref.kernel.shape[0]
        np.testing.assert_allclose(entry["velocities_px_per_s"], ref.kernel_estimate.velocities, rtol=1e-5, atol=1e-3)
        out, _ = read_image(tmp_path / entry["output"])
        np.testing.assert_allclose(out, ref.image, atol=0.5 / 255 + 1e-6)
        assert psnr(frame.sharp, out) > psnr(frame.sharp, frame.blurred) + 3.0
    # Two frames in flight (the default) give the frames and the report of one at a time.
    alone = deblur_recording(path, tmp_path / "alone", progress=False, overlap=False)
    assert [{k: v for k, v in e.items() if k != "timings_s"} for e in alone] == \
        [{k: v for k, v in e.items() if k != "timings_s"} for e in entries]
    for entry in entries:
        assert (tmp_path / "alone" / entry["output"]).read_bytes() == (tmp_path / entry["output"]).read_bytes()


def test_recording_reads_the_column_offsets_off_its_frames(moving_recording, tmp_path):
    """`column_noise="remove"` on a recording: one estimate of the sensor's column offsets from
    its frames (all three here), subtracted from every frame before deconvolution."""
    from jaxdeblur import estimate_column_offsets, open_recording, read_events
    from jaxdeblur._image import as_float_image, luminance
    from jaxdeblur.pipeline import deblur_recording

    _, path = moving_recording
    config = DeblurConfig(column_noise="remove")
    entries = deblur_recording(path, tmp_path, config=config, progress=False)
    rec = open_recording(path)
    frames = [fr.image for fr in rec.iter_frames(0, len(rec))]
    offsets = estimate_column_offsets(np.stack([luminance(as_float_image(f, "frame")) for f in frames]))
    events = read_events(path)
    for entry, frame in zip(entries, frames):
        t0, t1 = entry["exposure_s"]
        ref = deblur(events, frame, t0, t1, config=config, column_offsets=offsets)
        out, _ = read_image(tmp_path / entry["output"])
        np.testing.assert_allclose(out, ref.image, atol=0.5 / 255 + 1e-6)


def test_recording_with_varying_event_counts_compiles_the_estimator_once(moving_recording, tmp_path,
                                                                         monkeypatch):
    """Frames whose windows fall in different buckets on their own (the middle frame thinned
    to a third of its events) are all padded to the recording's longest window length: one
    window shape, hence one trace of the per-frame estimator, for the whole recording."""
    from jaxdeblur import KernelConfig, write_recording
    from jaxdeblur import _estimate, _solve
    from jaxdeblur.pipeline import deblur_recording

    seq, _ = moving_recording
    ev, mid = seq.events, seq.frames[1]
    inside = (ev.t >= mid.t_begin) & (ev.t < mid.t_end)
    keep = ~inside | (np.cumsum(inside) % 3 == 0)
    events = Events(ev.x[keep], ev.y[keep], ev.t[keep], ev.p[keep], ev.sensor_size)
    path = tmp_path / "varying.h5"
    write_recording(path, events, np.stack([f.blurred for f in seq.frames]),
                    [f.t_begin for f in seq.frames], [f.t_end for f in seq.frames])
    own = [_estimate.prepare_exposure(events, f.t_begin, f.t_end, KernelConfig()).windows.length
           for f in seq.frames]
    assert own[1] < own[0] == own[2], own  # on their own, two buckets
    # The recording's pre-scan counts them without building the windows.
    assert own == [_estimate.padded_window_length(events, f.t_begin, f.t_end, KernelConfig())
                   for f in seq.frames]

    shapes = []
    solve = _estimate.solve_windows

    def spy(windows, config, key):
        shapes.append(windows.x.shape)
        return solve(windows, config, key)

    monkeypatch.setattr(_estimate, "solve_windows", spy)
    before = _solve.num_traces()
    entries = deblur_recording(path, tmp_path / "out", config=DeblurConfig(deconv="wiener"), progress=False)
    assert [e["status"] for e in entries] == ["deblurred"] * 3
    assert shapes == [(KernelConfig().n_windows, max(own))] * 3
    assert _solve.num_traces() - before <= 1


def test_cli_shards_a_recording_over_forced_host_devices(moving_recording, tmp_path):
    """`--devices 2` on a CPU makes two host devices and shards each batch of frames over them:
    the same outputs as frame-by-frame on one device (in this process; batched and per-frame
    runs agree to 1e-3 px/s, tests/test_batch.py), to the solver's stopping tolerance (the
    partitioned program rounds some float32 sums differently, and a solve stops once its step is
    below `atol` px)."""
    from jaxdeblur import KernelConfig
    from jaxdeblur.pipeline import deblur_recording

    import subprocess
    import sys

    seq, path = moving_recording
    code = ("from jaxdeblur.cli import main; "
            f"assert main(['deblur', '--recording', {str(path)!r}, '--out-dir', {str(tmp_path / 'two')!r}, "
            "'--deconv', 'wiener', '--devices', '2']) == 0")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    two = json.loads((tmp_path / "two" / "report.json").read_text())["frames"]
    one = deblur_recording(path, tmp_path / "one", config=DeblurConfig(deconv="wiener"), progress=False)
    assert [e["status"] for e in two] == ["deblurred"] * 3
    for a, b, frame in zip(two, one, seq.frames):
        assert "kernel_solve_batch" in a["timings_s"]  # it went through the batched path
        config = KernelConfig()
        window = float(config.window_length) * (frame.t_end - frame.t_begin) / config.n_windows  # s
        moved = np.abs(np.subtract(a["velocities_px_per_s"], b["velocities_px_per_s"])) * window  # px
        assert moved.max() <= float(config.atol)
        img_a, _ = read_image(tmp_path / "two" / a["output"])
        img_b, _ = read_image(tmp_path / "one" / b["output"])
        np.testing.assert_allclose(img_a, img_b, atol=1 / 255 + 1e-6)
        assert psnr(frame.sharp, img_a) > psnr(frame.sharp, frame.blurred) + 3.0
