"""The photoreceptor-lag correction (`KernelConfig.pixel_lag`): its time remap, its statistic,
and its effect on the events of an independent band-limited pixel model (eventcv)."""

import json

import numpy as np
import pytest

import jaxdeblur as jd
from jaxdeblur import cli
from jaxdeblur._lag import LAG_MODES, RUN_SHIFT, interval_growth, run_start_events
from jaxdeblur._simulate import LOG_EPS, Esim


def packet(rows, size=(4, 4)):
    """`Events` from `(x, y, t, p)` rows (any order)."""
    x, y, t, p = (np.array(c) for c in zip(*rows))
    order = np.argsort(t, kind="stable")
    return jd.Events(x[order], y[order], t[order], p[order], size)


def test_run_start_events_moves_each_run_to_its_first_event():
    ev = packet([(1, 1, 0.0, 1), (1, 1, 0.2e-3, 1), (1, 1, 0.5e-3, 1), (1, 1, 5e-3, 1),
                 (1, 1, 0.3e-3, -1), (2, 0, 0.1e-3, 1), (2, 0, 0.9e-3, 1)])
    out = run_start_events(ev)
    got = sorted(zip(out.x.tolist(), out.y.tolist(), out.p.tolist(), np.round((out.t + RUN_SHIFT) * 1e6).tolist()))
    # Pixel (1, 1) ON: one run of three (0 to 0.5 ms) and one alone at 5 ms; its OFF event and
    # pixel (2, 0)'s run are runs of their own.
    want = sorted([(1, 1, 1, 0.0)] * 3 + [(1, 1, 1, 5000.0), (1, 1, -1, 300.0), (2, 0, 1, 100.0), (2, 0, 1, 100.0)])
    assert got == want
    assert np.all(np.diff(out.t) >= 0)


def test_interval_growth_tells_a_low_pass_run_from_an_even_one():
    tau, n = 0.8e-3, 8
    lagged = -tau * np.log(1.0 - np.arange(1, n) / n)  # threshold crossings of a step response
    shrinking = lagged[-1] - lagged[::-1]  # the same intervals in the reverse order
    rows = lambda times: [(0, 0, float(t), 1) for t in times] + [(2, 3, float(t) + 0.01, -1) for t in times]
    assert interval_growth(packet(rows(lagged))) == 1.0
    assert interval_growth(packet(rows(shrinking))) == 0.0
    assert np.isnan(interval_growth(packet([(0, 0, 0.0, 1), (1, 0, 0.0, 1)])))


def eventcv_events(sim, cutoff_hz: float) -> jd.Events:
    """Events of an independent pixel model (`eventcv.simulate`: a first-order photoreceptor
    with the cut-off `cutoff_hz` for a white pixel, its default noise) watching the
    simulation's own sub-frames, at most 0.25 px of motion apart."""
    import eventcv

    t0, t1 = sim.t_begin - 0.25 * (sim.t_end - sim.t_begin), sim.t_end + 0.25 * (sim.t_end - sim.t_begin)
    grid = np.linspace(t0, t1, 2001)
    length = np.linalg.norm(np.diff(sim.displacement(grid), axis=0), axis=1).sum()
    times = np.linspace(t0 + 1e-9, t1 - 1e-9, max(int(np.ceil(length / 0.25)) + 1, 16))
    frames = np.stack([np.clip(sim.frame_at(float(t)), 0, 1) for t in times]).astype(np.float32)
    a = eventcv.simulate(frames, fps=1.0 / (times[1] - times[0]), seed=0, cutoff_hz=cutoff_hz).numpy()
    return jd.Events(a[:, 0].astype(np.int32), a[:, 1].astype(np.int32), times[0] + a[:, 2] * 1e-6,
                     np.where(a[:, 3] > 0, 1, -1).astype(np.int8), sim.events.sensor_size)


@pytest.fixture(scope="module")
def wave():
    """A turning path on a small sensor (few ESIM events: eventcv makes the events)."""
    return jd.simulate("camera", "wave", sensor_size=(160, 120), blur_length=30.0, seed=4,
                       contrast_threshold=2.0)


@pytest.fixture(scope="module")
def band_limited(wave):
    """eventcv's events of `wave` at its default 200 Hz."""
    return eventcv_events(wave, 200.0)


def test_correct_restores_a_band_limited_pixels_kernel(wave, band_limited):
    """eventcv's pixel at its default 200 Hz lags: the run-start times give the turning path's
    kernel back; and its runs' intervals grow, where a fast (1e5 Hz) pixel's grow about half of
    the time."""
    sim = wave
    off = jd.estimate_kernel(band_limited, sim.t_begin, sim.t_end)
    fixed = jd.estimate_kernel(band_limited, sim.t_begin, sim.t_end, config=jd.KernelConfig(pixel_lag="correct"))
    ncc_off, ncc_fixed = jd.kernel_ncc(off.kernel, sim.kernel), jd.kernel_ncc(fixed.kernel, sim.kernel)
    assert off.pixel_lag is None and fixed.pixel_lag["mode"] == "correct"
    assert ncc_fixed > ncc_off + 0.2, (ncc_off, ncc_fixed)  # measured 0.63 -> 0.96
    fast = eventcv_events(sim, 1e5)
    lagging = interval_growth(band_limited.time_slice(sim.t_begin, sim.t_end))
    assert fixed.pixel_lag["interval_growth"] == lagging
    assert lagging > interval_growth(fast.time_slice(sim.t_begin, sim.t_end)) + 0.05  # measured 0.62, 0.52


def test_simulated_photoreceptor_follows_the_first_order_step_response():
    """`Esim` with a photoreceptor: after a step of intensity, the k-th event of the run comes
    at `-tau ln(1 - k C / step)`, `tau = 1 / (2 pi f)` at the new intensity's cut-off."""
    c, i0, i1, hz, dt = 0.1, 0.2, 0.8, 200.0, 10e-6
    log = lambda i: np.full((1, 1), np.log(i + LOG_EPS))  # noqa: E731
    esim = Esim(log(i0), 0.0, c, c, 0.0, photoreceptor_hz=hz)
    times = np.concatenate([esim.step(log(i1), (k + 1) * dt)[1] for k in range(2000)])
    tau = 1.0 / (2 * np.pi * hz * (255 * i1 + 20) / 275)
    step = np.log(i1 + LOG_EPS) - np.log(i0 + LOG_EPS)
    k = np.arange(1, int(step / c) + 1)
    np.testing.assert_allclose(times, -tau * np.log(1 - k * c / step), atol=2 * dt)


def test_simulator_photoreceptor_lags_and_correct_undoes_it():
    """jaxdeblur's own simulator with a 200 Hz photoreceptor: the turning path's kernel is
    lost as eventcv's pixel loses it, and the run-start times give it back; without the
    photoreceptor, the same scene's events are the ideal ones."""
    kw = dict(sensor_size=(160, 120), blur_length=30.0, seed=4)
    ideal, lagging = jd.simulate("camera", "wave", **kw), jd.simulate("camera", "wave", photoreceptor_hz=200.0, **kw)
    assert lagging.params["photoreceptor_hz"] == 200.0 and ideal.params["photoreceptor_hz"] is None
    # One window length for every estimate of this file (the ideal scene's and eventcv's
    # bucket): one compiled program; padding changes no result.
    pad = dict(min_length=49152)
    off = jd.estimate_kernel(lagging.events, lagging.t_begin, lagging.t_end, **pad)
    fixed = jd.estimate_kernel(lagging.events, lagging.t_begin, lagging.t_end,
                               config=jd.KernelConfig(pixel_lag="correct"), **pad)
    ncc_ideal = jd.kernel_ncc(jd.estimate_kernel(ideal.events, ideal.t_begin, ideal.t_end, **pad).kernel, ideal.kernel)
    ncc_off, ncc_fixed = jd.kernel_ncc(off.kernel, lagging.kernel), jd.kernel_ncc(fixed.kernel, lagging.kernel)
    assert ncc_ideal > 0.95 and ncc_off < ncc_ideal - 0.2 and ncc_fixed > ncc_off + 0.2, (ncc_ideal, ncc_off, ncc_fixed)
    # measured 0.986, 0.639, 0.914
    with pytest.raises(jd.InputError, match="photoreceptor_hz"):
        jd.simulate("camera", "wave", photoreceptor_hz=0.0, **kw)


def test_pixel_lag_rejects_an_unknown_mode():
    with pytest.raises(ValueError, match="pixel_lag"):
        jd.KernelConfig(pixel_lag="auto")
    assert cli.LAG_MODES == LAG_MODES


def test_command_line_reports_the_pixel_lag(tmp_path, wave, band_limited):
    """`jaxdeblur kernel --pixel-lag correct` says so in its report."""
    sim, ev = wave, band_limited
    path = tmp_path / "events.txt"  # ECD text: t (s) x y p
    np.savetxt(path, np.c_[ev.t, ev.x, ev.y, (ev.p > 0).astype(int)], fmt=["%.9f", "%d", "%d", "%d"])
    report = tmp_path / "report.json"
    assert cli.main(["kernel", "--events", str(path), "--exposure", repr(sim.t_begin), repr(sim.t_end),
                     "--pixel-lag", "correct", "--out", str(tmp_path / "k.npy"), "--report", str(report)]) == 0
    lag = json.loads(report.read_text())["pixel_lag"]
    assert lag["mode"] == "correct" and lag["interval_growth"] > 0.55
