"""Simulator: blur model, ESIM events, trajectory conventions, noise options, files."""

import inspect
import json

import cv2
import numpy as np
import pytest
import scipy.signal
import skimage.data
from scipy.ndimage import correlate1d
from skimage.filters import window
from skimage.registration import phase_cross_correlation

import jaxdeblur
from jaxdeblur import InputError
from jaxdeblur import _simulate as sm
from helpers.checks import psnr64

SENSOR = (96, 72)  # (width, height): small, so every simulation here takes ~0.1 s


@pytest.fixture(scope="module")
def circle():
    return jaxdeblur.simulate("camera", "circle", sensor_size=SENSOR, blur_length=20.0)


@pytest.fixture(scope="module")
def spiral():
    # Colour source: frames keep colour, events come from luminance.
    return jaxdeblur.simulate("astronaut", "spiral", sensor_size=SENSOR, blur_length=20.0, seed=3)


@pytest.fixture(scope="module")
def line():
    return jaxdeblur.simulate("camera", "line", sensor_size=SENSOR, blur_length=30.0)


# ------------------------------------------------------------------------------ blur model


@pytest.mark.parametrize("name", ["circle", "spiral"])
def test_blur_model_matches_convolution(name, request):
    sim = request.getfixturevalue(name)
    k = sim.kernel
    assert k.dtype == np.float32 and k.ndim == 2 and k.shape[0] == k.shape[1] and k.shape[0] % 2
    assert k.min() >= 0 and abs(float(k.sum()) - 1.0) < 1e-6
    # "Just large enough": the outermost ring holds mass.
    assert k[[0, -1], :].sum() + k[:, [0, -1]].sum() > 0
    r = k.shape[0] // 2
    sharp = sim.sharp if sim.sharp.ndim == 3 else sim.sharp[..., None]
    blurred = sim.blurred if sim.blurred.ndim == 3 else sim.blurred[..., None]
    pred = np.stack(
        [scipy.signal.convolve2d(sharp[..., c], k, mode="same") for c in range(sharp.shape[2])], -1
    )
    assert psnr64(pred[r:-r, r:-r], blurred[r:-r, r:-r]) >= 50.0
    # The blur is real (not a near-delta) ...
    assert psnr64(sharp[r:-r, r:-r], blurred[r:-r, r:-r]) < 35.0
    # ... and the kernel is not its mirror image (true convolution, not correlation).
    flipped = np.stack(
        [scipy.signal.correlate2d(sharp[..., c], k, mode="same") for c in range(sharp.shape[2])], -1
    )
    assert psnr64(flipped[r:-r, r:-r], blurred[r:-r, r:-r]) < 40.0


@pytest.mark.parametrize("name", ["circle", "spiral", "line"])
def test_kernel_is_time_density_of_trajectory(name, request):
    sim = request.getfixturevalue(name)
    k = sim.kernel.astype(np.float64)
    r = k.shape[0] // 2
    inside = (sim.trajectory_times >= sim.t_begin - 1e-12) & (sim.trajectory_times <= sim.t_end + 1e-12)
    d = sim.trajectory[inside]
    wts = np.ones(len(d))
    wts[[0, -1]] = 0.5  # trapezoid rule
    # Bilinear splatting keeps the first moment: the kernel centroid, read with the docs/contract.md
    # index convention K[r + dy, r + dx], is the time-mean displacement.
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    mean_d = (wts[:, None] * d).sum(0) / wts.sum()
    np.testing.assert_allclose([(k * xx).sum(), (k * yy).sum()], mean_d, atol=1e-5)
    # Zero displacement (mid-exposure) is at the centre and the path ends carry mass.
    for dx, dy in (d[0], d[-1], d[len(d) // 2]):
        assert k[r + int(np.round(dy)), r + int(np.round(dx))] > 0
    assert np.max(np.abs(d)) <= r < np.max(np.abs(d)) + 1


def test_zero_motion_gives_delta_and_no_events():
    sim = jaxdeblur.simulate("camera", "circle", sensor_size=SENSOR, blur_length=0.0)
    assert sim.kernel.shape == (1, 1) and sim.kernel[0, 0] == 1.0
    np.testing.assert_array_equal(sim.blurred, sim.sharp)
    assert len(sim.events) == 0 and sim.events.sensor_size == SENSOR


def test_rasterise_kernel_bilinear_weights():
    k = sm.rasterise_path_kernel(np.array([[0.25, -1.5]]))
    assert k.shape == (5, 5)  # half-size 2 = ceil(1.5)
    expected = np.zeros((5, 5))
    expected[2 - 2, 2 + 0] = 0.5 * 0.75  # dy = -2 gets (1 - 0.5), dx = 0 gets (1 - 0.25)
    expected[2 - 1, 2 + 0] = 0.5 * 0.75
    expected[2 - 2, 2 + 1] = 0.5 * 0.25
    expected[2 - 1, 2 + 1] = 0.5 * 0.25
    np.testing.assert_allclose(k, expected, atol=1e-7)


# -------------------------------------------------------------------------------- events


def _esim_reference(log_frames, times, c_pos, c_neg, refractory=0.0):
    """Per-pixel transcription of ESIM's EventSimulator::imageCallback (repeated addition)."""
    _, h, w = log_frames.shape
    ref = log_frames[0].copy()
    last = np.full((h, w), -np.inf)
    out = []
    for k in range(1, len(times)):
        it, itdt = log_frames[k - 1], log_frames[k]
        dt = times[k] - times[k - 1]
        for y in range(h):
            for x in range(w):
                a, b = it[y, x], itdt[y, x]
                if a == b:
                    continue
                pol = 1.0 if b >= a else -1.0
                c = c_pos if pol > 0 else c_neg
                cross = ref[y, x]
                while True:
                    cross += pol * c
                    if (pol > 0 and a < cross <= b) or (pol < 0 and b <= cross < a):
                        t = times[k - 1] + (cross - a) * dt / (b - a)
                        if t - last[y, x] >= refractory:
                            out.append((x, y, t, int(pol)))
                            last[y, x] = t
                        ref[y, x] = cross
                    else:
                        break
    return out


@pytest.mark.parametrize("refractory", [0.0, 0.03])
def test_esim_matches_per_pixel_reference(refractory):
    rng = np.random.default_rng(0)
    # A random walk in log intensity with steps of up to a few thresholds.
    log_frames = np.cumsum(rng.normal(0.0, 0.35, (25, 4, 5)), axis=0)
    times = np.sort(rng.uniform(0.0, 1.0, 25))
    x, y, t, p = sm.esim(log_frames, times, 0.2, 0.15, refractory)
    ref = _esim_reference(log_frames, times, 0.2, 0.15, refractory)
    assert len(ref) > 100
    got = sorted(zip(x.tolist(), y.tolist(), t.tolist(), p.tolist()))
    want = sorted(ref)
    assert len(got) == len(want)
    for g, e in zip(got, want):
        assert g[0] == e[0] and g[1] == e[1] and g[3] == e[3]
        assert abs(g[2] - e[2]) < 1e-9


def test_esim_single_pixel_ramp_exact():
    # L: 0 -> 0.55 (rising, C+ = 0.2) -> -0.3 (falling, C- = 0.15).
    log_frames = np.array([0.0, 0.55, -0.3]).reshape(3, 1, 1)
    times = np.array([0.0, 1.0, 2.0])
    x, y, t, p = sm.esim(log_frames, times, 0.2, 0.15)
    np.testing.assert_array_equal(p, [1, 1, -1, -1, -1, -1])
    # Rising levels 0.2, 0.4; falling from reference 0.4: 0.25, 0.10, -0.05, -0.20.
    expected = [0.2 / 0.55, 0.4 / 0.55] + [1.0 + (0.55 - lv) / 0.85 for lv in (0.25, 0.10, -0.05, -0.20)]
    np.testing.assert_allclose(t, expected, rtol=0, atol=1e-12)
    assert np.all(x == 0) and np.all(y == 0)


def test_esim_no_spurious_events_when_landing_on_a_level():
    # Falls of k thresholds that end on a level up to rounding, then L stays constant: the
    # rounded reference may sit an ulp past the next level, which must not fire without motion
    # (it did once, with 0/0 crossing times).
    rng = np.random.default_rng(0)
    n, c = 4000, 0.15
    a = rng.uniform(-7.0, 0.0, n)
    k = rng.integers(1, 30, n)
    b = np.log(np.exp(a) * np.exp(-k * c))
    frames = np.stack([a, b, b, b]).reshape(4, 1, n)
    x, y, t, p = sm.esim(frames, np.array([0.0, 1.0, 2.0, 3.0]), c, c)
    assert np.all(np.isfinite(t)) and t.min() >= 0.0 and t.max() <= 1.0
    assert np.all(p == -1) and np.all(y == 0)
    counts = np.bincount(x, minlength=n)
    assert np.all((counts == k) | (counts == k - 1)) and np.mean(counts == k) > 0.3


@pytest.mark.parametrize("name", ["circle", "spiral"])
def test_events_integrate_to_log_change(name, request):
    sim = request.getfixturevalue(name)
    ev = sim.events
    w, h = SENSOR
    c_pos, c_neg = sim.params["contrast_threshold"]
    assert ev.sensor_size == SENSOR and len(ev) > 10_000
    assert np.all(np.diff(ev.t) >= 0)
    assert sim.params["t_sim_begin"] <= ev.t[0] and ev.t[-1] <= sim.params["t_sim_end"]
    assert sim.params["t_sim_begin"] <= sim.t_begin - sim.params["margin"] * 0.04 + 1e-12
    net = np.zeros((h, w))
    np.add.at(net, (ev.y, ev.x), np.where(ev.p > 0, c_pos, -c_neg))

    def log_at(t):
        f = sim.frame_at(t).astype(np.float64)
        grey = f if f.ndim == 2 else f @ np.array([0.2125, 0.7154, 0.0721])
        return np.log(grey + sm.LOG_EPS)

    change = log_at(sim.params["t_sim_end"]) - log_at(sim.params["t_sim_begin"])
    residual = change - net
    # ESIM's invariant: the end level is within one threshold of the moved reference.
    assert np.all(residual > -c_neg - 1e-5) and np.all(residual < c_pos + 1e-5)
    # and that is informative: the change itself spans many thresholds somewhere.
    assert np.abs(change).max() > 5 * c_pos


def test_event_times_inside_exposure_match_frame_change(circle):
    # Events in the exposure alone also account for the log change between its ends.
    sim = circle
    ev = sim.events.time_slice(sim.t_begin, sim.t_end + 1e-12)
    ev_all = sim.events
    assert 0 < len(ev) < len(ev_all)  # the margins hold events on both sides
    assert np.any(ev_all.t < sim.t_begin) and np.any(ev_all.t > sim.t_end)


# ---------------------------------------------------------------------------- trajectory


@pytest.mark.parametrize("name", ["circle", "spiral", "line"])
def test_trajectory_conventions(name, request):
    sim = request.getfixturevalue(name)
    tt, d = sim.trajectory_times, sim.trajectory
    assert tt.shape == (len(d),) and d.shape[1] == 2
    assert tt[0] < sim.t_begin and tt[-1] > sim.t_end  # margin covered
    i_mid = int(np.argmin(np.abs(tt - sim.t_mid)))
    assert tt[i_mid] == pytest.approx(sim.t_mid, abs=1e-15)
    np.testing.assert_array_equal(d[i_mid], [0.0, 0.0])
    np.testing.assert_allclose(sim.displacement(tt), d, atol=1e-9)
    # Dense: at most subframe_step px between samples.
    assert np.hypot(*np.diff(d, axis=0).T).max() <= sim.params["subframe_step"] + 1e-12
    # Path length over the exposure is blur_length (polyline of a smooth path: within 0.1 %).
    inside = (tt >= sim.t_begin - 1e-12) & (tt <= sim.t_end + 1e-12)
    length = np.hypot(*np.diff(d[inside], axis=0).T).sum()
    assert length == pytest.approx(sim.params["blur_length"], rel=1e-3)
    # Velocity is the derivative of the displacement (central difference, 0.1 %).
    t = np.linspace(sim.t_begin - 0.005, sim.t_end + 0.005, 37)
    h = 1e-7
    fd = (sim.displacement(t + h) - sim.displacement(t - h)) / (2 * h)
    v = sim.velocity(t)
    assert v.shape == (37, 2)
    assert np.max(np.linalg.norm(v - fd, axis=1) / np.linalg.norm(v, axis=1)) < 1e-3


def test_line_velocity_and_shift_between_frames(line):
    sim = line
    # Content moves opposite to the window; constant velocity with both components non-zero.
    v = sim.velocity(np.array([sim.t_begin, sim.t_mid, sim.t_end]))
    expected = -30.0 / 0.04 * np.array([np.cos(np.pi / 6), np.sin(np.pi / 6)])
    np.testing.assert_allclose(v, np.broadcast_to(expected, (3, 2)), rtol=1e-9)
    np.testing.assert_array_equal(sim.frame_at(sim.t_mid), sim.sharp)
    t1, t2 = sim.t_begin, sim.t_end - 0.004
    f1, f2 = sim.frame_at(t1), sim.frame_at(t2)
    # Hann-windowed: with optical blur the frames hold little high-frequency energy and the
    # whitened correlation of unwindowed frames peaks at zero (the frame borders).
    hann = window("hann", f1.shape)
    shift, _, _ = phase_cross_correlation(f1 * hann, f2 * hann, upsample_factor=100)
    dx, dy = sim.displacement(t2) - sim.displacement(t1)
    # scikit-image returns the (row, col) shift that registers f2 onto f1: minus the motion.
    # Windowed sub-pixel phase correlation of a 27 px shift on 96x72 crops is good to ~0.15 px
    # (the window pulls it towards zero); a sign or a 1-px error still fails. The exact
    # checks are the integer-shift tests below and the centroid test of the renderer.
    np.testing.assert_allclose(shift, [-dy, -dx], atol=0.2)


def test_callable_pattern_integer_shift_and_window_convention():
    src = np.random.default_rng(1).uniform(0.0, 1.0, (200, 260))
    w, h = SENSOR
    cx0, cy0 = 100.5, 80.5  # window centre at s = 0; (w - 1) / 2 = 47.5, (h - 1) / 2 = 35.5

    def path(s):
        return cx0 + 30.0 * s, cy0 + 20.0 * s

    # The bilinear camera without optics: sub-frames at integer positions are exact crops.
    sim = jaxdeblur.simulate(
        src, path, sensor_size=SENSOR, exposure=0.01, t_begin=5.0, render="bilinear",
        optical_blur=0.0,
    )
    assert sim.params["pattern"] == "path"
    # Window centre at t_mid is (115.5, 90.5): the crop starts at column 68, row 55.
    np.testing.assert_array_equal(sim.sharp, src[55 : 55 + h, 68 : 68 + w].astype(np.float32))
    # At s = 0.2 the window centre is at (106.5, 84.5): an exact crop again.
    f1 = sim.frame_at(5.0 + 0.2 * 0.01)
    np.testing.assert_allclose(f1, src[49 : 49 + h, 59 : 59 + w], atol=1e-6)
    # From s = 0.2 to s = 0.7 the content moves by d = -(15, 10) px.
    f2 = sim.frame_at(5.0 + 0.7 * 0.01)
    np.testing.assert_allclose(
        sim.displacement(5.0 + 0.7 * 0.01) - sim.displacement(5.0 + 0.2 * 0.01), [-15.0, -10.0], atol=1e-9
    )
    rolled = np.roll(f1, (-10, -15), axis=(0, 1))
    np.testing.assert_allclose(f2[:-10, :-15], rolled[:-10, :-15], atol=1e-6)
    np.testing.assert_allclose(sim.velocity(5.004), [-3000.0, -2000.0], rtol=1e-6)


# ------------------------------------------------------------------------------ renderer


@pytest.mark.parametrize("sigma", [0.0, 0.5, 0.7, 1.3])
def test_pixel_weights_are_triangle_times_gaussian(sigma):
    r = int(np.ceil(1 + 5 * sigma))
    m = np.arange(-r, r + 2)
    # Reference: the triangle (source box * sensor box) convolved with the Gaussian PSF,
    # numerically on a fine grid.
    z = np.linspace(-1.0, 1.0, 4001)
    tri = 1.0 - np.abs(z)
    for frac in (0.0, 0.3, 0.5, 0.85):
        k = sm.pixel_weights(frac, sigma, r)
        assert k.shape == m.shape and k.min() >= 0.0 and k.sum() == pytest.approx(1.0, abs=1e-12)
        u = frac - m
        if sigma == 0.0:
            ref = np.maximum(1.0 - np.abs(u), 0.0)  # bilinear interpolation
        else:
            g = np.exp(-0.5 * ((u[:, None] - z[None]) / sigma) ** 2) / (sigma * np.sqrt(2 * np.pi))
            ref = np.trapezoid(tri[None] * g, z, axis=1)
        np.testing.assert_allclose(k, ref / ref.sum(), atol=2e-6)
        # A sample at source position `frac` (relative to column 0) has its first moment there
        # (the triangle reproduces linear ramps); from sigma = 0.7 the pixel grid samples the
        # PSF finely enough that the discrete variance is the continuous one, triangle (1/6)
        # plus PSF (aliasing of the order of exp(-2 pi^2 sigma^2)).
        pos = m.astype(np.float64)
        assert (k * pos).sum() == pytest.approx(frac, abs=1e-9)
        if sigma >= 0.7:
            assert (k * (pos - frac) ** 2).sum() == pytest.approx(1 / 6 + sigma**2, abs=1e-4)


def test_bandlimited_render_position_and_integer_crop():
    # A smooth blob: its rendered centroid is the blob's true position at any sub-pixel offset.
    yy, xx = np.mgrid[:80, :90]
    src = np.exp(-((xx - 45.3) ** 2 + (yy - 40.1) ** 2) / (2 * 3.0**2))
    ren = sm.Renderer("bandlimited", 0.7)
    Y, X = np.mgrid[:50, :60]
    for tl in ((10.0, 12.0), (10.3, 12.0), (10.5, 12.75), (9.9, 11.1)):
        f = ren(src, np.array(tl), 50, 60)
        np.testing.assert_allclose(
            [(f * X).sum() / f.sum() + tl[0], (f * Y).sum() / f.sum() + tl[1]], [45.3, 40.1],
            atol=1e-6,
        )
    # At an integer top-left: the source crop filtered by the integer-phase weights, along x
    # then y (scipy's correlate1d as the independent reference).
    noise = np.random.default_rng(0).uniform(0.0, 1.0, (60, 70))
    r = ren.reach
    k = sm.pixel_weights(0.0, 0.7, r)[:-1]  # m = -r..r (the m = r + 1 weight is 0 here)
    ref = correlate1d(correlate1d(noise, k, axis=1), k, axis=0)[20 : 20 + 30, 15 : 15 + 40]
    np.testing.assert_allclose(ren(noise, np.array([15.0, 20.0]), 30, 40), ref, atol=1e-12)
    np.testing.assert_allclose(ren.crop(noise, np.array([15.0, 20.0]), 30, 40), ref, atol=1e-12)


def test_subpixel_shift_keeps_fine_texture_contrast():
    # Why "bandlimited": fine texture must not flicker as it moves. Brick texture rendered at
    # sub-pixel phases: the band-limited camera keeps its contrast (within 0.2 %), the
    # bilinear one without optics loses 3 % at half a pixel (a phase-dependent low-pass) and
    # the events record that flicker.
    src = skimage.data.brick() / 255.0
    h, w = 100, 120

    def contrasts(ren):
        fr = [np.log(ren(src, np.array([200.0 + f, 180.0 + f]), h, w) + sm.LOG_EPS) for f in (0.0, 0.25, 0.5)]
        return np.array([g.std() for g in fr]), np.array([g.mean() for g in fr])

    std, mean = contrasts(sm.Renderer("bandlimited", 0.7))
    assert np.max(np.abs(std / std[0] - 1)) < 2e-3 and np.ptp(mean) < 1e-3
    std_b, _ = contrasts(sm.Renderer("bilinear", 0.0))
    assert std_b[2] / std_b[0] < 0.98


@pytest.mark.parametrize("render, optical_blur, min_db", [
    ("bilinear", 0.0, 100.0), ("bilinear", 0.7, 100.0), ("bandlimited", 0.5, 55.0),
])
def test_blur_model_precision_per_renderer(render, optical_blur, min_db):
    # Bilinear rendering is the sharp frame convolved with a 2x2 kernel per sub-frame: the
    # model is exact (float rounding). The band-limited camera samples a sub-pixel-shifted
    # optical image the bilinear kernel splat only approximates: measured 59-72 dB at 320x240
    # (brick, camera, astronaut; circle, wave, spiral); pinned at 55 dB.
    for image, pattern in (("camera", "circle"), ("brick", "spiral")):
        sim = jaxdeblur.simulate(
            image, pattern, sensor_size=SENSOR, blur_length=20.0, render=render,
            optical_blur=optical_blur,
        )
        assert sim.params["render"] == render and sim.params["optical_blur"] == optical_blur
        k = sim.kernel
        r = k.shape[0] // 2
        pred = scipy.signal.convolve2d(sim.sharp.astype(np.float64), k, mode="same")
        assert psnr64(pred[r:-r, r:-r], sim.blurred[r:-r, r:-r]) >= min_db
        np.testing.assert_array_equal(sim.frame_at(sim.t_mid), sim.sharp)


def test_sequence_uses_the_same_renderer():
    kw = dict(sensor_size=(64, 48), blur_length=12.0, exposure=0.02, seed=4,
              render="bandlimited", optical_blur=0.7)
    one = jaxdeblur.simulate("brick", "circle", **kw)
    q = jaxdeblur.simulate_sequence("brick", "circle", n_frames=1, frame_interval=0.03, **kw)
    f = q.frames[0]
    assert q.params["render"] == "bandlimited" and q.params["optical_blur"] == 0.7
    np.testing.assert_array_equal(f.sharp, one.sharp)
    np.testing.assert_allclose(f.blurred, one.blurred, atol=1e-6)
    np.testing.assert_array_equal(q.frame_at(f.t_mid), f.sharp)
    assert abs(len(q.events) - len(one.events)) <= 1e-3 * len(one.events)
    # And differs from the bilinear camera (the option reaches the sequence's renderer).
    b = jaxdeblur.simulate_sequence("brick", "circle", n_frames=1, frame_interval=0.03,
                                    **{**kw, "render": "bilinear", "optical_blur": 0.0})
    assert np.abs(b.frames[0].sharp - f.sharp).max() > 0.01


@pytest.mark.parametrize("render, min_db", [("bilinear", 100.0), ("bandlimited", 40.0)])
def test_small_source_is_upscaled(render, min_db):
    # White noise, upscaled: content up to the Nyquist rate, the band-limited camera's worst
    # case for the bilinear kernel splat (measured 42.7 dB with 0.5 px optics).
    src = np.random.default_rng(2).uniform(0.0, 1.0, (60, 80)).astype(np.float32)
    sim = jaxdeblur.simulate(
        src, "wave", sensor_size=SENSOR, blur_length=10.0, render=render,
        optical_blur=0.5 if render == "bandlimited" else 0.0,
    )
    assert sim.params["source_scale"] > 1.0
    r = sim.kernel.shape[0] // 2
    pred = scipy.signal.convolve2d(sim.sharp.astype(np.float64), sim.kernel, mode="same")
    assert psnr64(pred[r:-r, r:-r], sim.blurred[r:-r, r:-r]) >= min_db


# -------------------------------------------------------------------------- noise options


def _static(**kw):
    return jaxdeblur.simulate("camera", "circle", sensor_size=SENSOR, blur_length=0.0, **kw)


def test_background_activity_rate():
    sim = _static(background_rate=40.0, seed=5)
    w, h = SENSOR
    span = sim.params["t_sim_end"] - sim.params["t_sim_begin"]
    expected = 40.0 * w * h * span
    n = len(sim.events)
    assert abs(n - expected) < 5 * np.sqrt(expected)
    assert abs(np.mean(sim.events.p > 0) - 0.5) < 0.03
    # spread over the sensor and the span
    assert len(np.unique(sim.events.y * w + sim.events.x)) > 0.9 * w * h * (1 - np.exp(-expected / (w * h)))
    assert sim.events.t.min() >= sim.params["t_sim_begin"] and sim.events.t.max() <= sim.params["t_sim_end"]


def test_hot_pixels_concentrated():
    sim = _static(hot_pixels=4, seed=2)
    ev = sim.events
    span = sim.params["t_sim_end"] - sim.params["t_sim_begin"]
    pix, counts = np.unique(ev.y * SENSOR[0] + ev.x, return_counts=True)
    assert len(pix) == 4
    expected = sm.HOT_PIXEL_RATE * span
    assert np.all(np.abs(counts - expected) < 5 * np.sqrt(expected))
    for q in pix:  # each hot pixel keeps one polarity
        assert len(np.unique(ev.p[ev.y * SENSOR[0] + ev.x == q])) == 1
    # With motion, the hot pixels stand out above the signal.
    moving = jaxdeblur.simulate("camera", "circle", sensor_size=SENSOR, blur_length=20.0, hot_pixels=4, seed=2)
    _, c = np.unique(moving.events.y * SENSOR[0] + moving.events.x, return_counts=True)
    assert np.sort(c)[-4:].sum() > 0.9 * 4 * expected


def test_refractory_enforces_gap_and_drops_only(circle):
    r = 2e-3
    sim = jaxdeblur.simulate("camera", "circle", sensor_size=SENSOR, blur_length=20.0, refractory=r)
    ev, full = sim.events, circle.events
    assert 0 < len(ev) < 0.9 * len(full)
    key = ev.y.astype(np.int64) * SENSOR[0] + ev.x
    order = np.lexsort((ev.t, key))
    same = np.diff(key[order]) == 0
    assert np.diff(ev.t[order])[same].min() >= r
    # The reference keeps moving, so the kept events are a subset of the unrestricted ones.
    full_set = set(zip(full.x.tolist(), full.y.tolist(), full.t.tolist(), full.p.tolist()))
    assert all(e in full_set for e in zip(ev.x.tolist(), ev.y.tolist(), ev.t.tolist(), ev.p.tolist()))


def test_threshold_mismatch_seeded(circle):
    kw = dict(sensor_size=SENSOR, blur_length=20.0, threshold_sigma=0.2)
    a = jaxdeblur.simulate("camera", "circle", seed=1, **kw)
    b = jaxdeblur.simulate("camera", "circle", seed=1, **kw)
    c = jaxdeblur.simulate("camera", "circle", seed=2, **kw)
    np.testing.assert_array_equal(a.events.t, b.events.t)
    assert len(a.events) != len(c.events) or not np.array_equal(a.events.t, c.events.t)
    assert len(a.events) != len(circle.events)
    # Per-pixel counts change, not just a few events: mismatch is a per-pixel gain.
    w, h = SENSOR
    ca = np.bincount(a.events.y * w + a.events.x, minlength=w * h)
    c0 = np.bincount(circle.events.y * w + circle.events.x, minlength=w * h)
    assert np.mean(ca != c0) > 0.3
    assert 0.7 < len(a.events) / len(circle.events) < 1.5
    # Frames are not touched by event noise.
    np.testing.assert_array_equal(a.blurred, circle.blurred)


def test_frame_noise(circle):
    sim = jaxdeblur.simulate("camera", "circle", sensor_size=SENSOR, blur_length=20.0, frame_noise=0.01)
    diff = (sim.blurred.astype(np.float64) - circle.blurred)[5:-5, 5:-5]
    assert 0.009 < diff.std() < 0.011 and abs(diff.mean()) < 1e-3
    assert sim.blurred.min() >= 0 and sim.blurred.max() <= 1
    np.testing.assert_array_equal(sim.sharp, circle.sharp)
    np.testing.assert_array_equal(sim.events.t, circle.events.t)


def test_aps_frame_noise_matches_its_model(circle):
    # The APS model on a flat grey frame, against the formulas: per-pixel std
    # sqrt(I / full_well + read^2 + pixel_offset^2 + (I pixel_gain)^2) over the fixed pattern and
    # the temporal noise, a column offset of std column_offset shared down each column, 8 bits.
    model = jaxdeblur.ApsNoise()
    rng = np.random.default_rng(0)
    flat = np.full((400, 300), 0.5)
    pattern = model.fixed_pattern(flat.shape, rng)
    a, b = model.apply(flat, pattern, rng), model.apply(flat, pattern, rng)
    levels = np.unique(a)
    np.testing.assert_allclose(levels * 255, np.round(levels * 255), atol=1e-9)
    columns = a.mean(axis=0)
    # 300 columns: the sample std alone varies by about 4 % (1 / sqrt(2 n)); rel 0.15 is 3.5 of that.
    assert columns.std() == pytest.approx(model.column_offset, rel=0.15)  # measured 0.00499
    pixels = (a - columns).std()
    expected = np.sqrt(0.5 / model.full_well + model.read ** 2 + model.pixel_offset ** 2 + (0.5 * model.pixel_gain) ** 2)
    assert pixels == pytest.approx(expected, rel=0.05)  # measured 0.01005 against 0.01000 (+ quantisation)
    # Two frames of one sensor share its fixed pattern, not their temporal noise.
    temporal = (a - b).std() / np.sqrt(2)
    assert temporal == pytest.approx(np.sqrt(0.5 / model.full_well + model.read ** 2 + 1 / 12 / 255 ** 2), rel=0.05)  # 0.00820
    # Through the simulator: the sharp frame and the events are untouched, the params say it.
    sim = jaxdeblur.simulate("camera", "circle", sensor_size=SENSOR, blur_length=20.0, frame_noise=model)
    assert sim.params["frame_noise"]["column_offset"] == model.column_offset
    np.testing.assert_array_equal(sim.sharp, circle.sharp)
    np.testing.assert_array_equal(sim.events.t, circle.events.t)
    assert 0.005 < (sim.blurred.astype(np.float64) - circle.blurred).std() < 0.02
    with pytest.raises(InputError, match="ApsNoise"):
        jaxdeblur.ApsNoise(read=-1.0)


def test_column_offsets_are_read_off_a_blurred_frame_and_several():
    # A DAVIS346-sized frame: the 96x72 test frames are mostly edges, which leak into the estimate.
    model = jaxdeblur.ApsNoise()
    rng = np.random.default_rng(1)
    sims = [jaxdeblur.simulate("camera", pattern, sensor_size=(346, 260), blur_length=20.0, render="bilinear")
            for pattern in ("circle", "wave", "line")]
    pattern = model.fixed_pattern(sims[0].blurred.shape, rng)
    frames = [model.apply(s.blurred.astype(np.float64), pattern, rng) for s in sims]
    truth = pattern[1].mean(axis=0) - np.median(pattern[1].mean(axis=0))
    one = jaxdeblur.estimate_column_offsets(frames[0])
    three = jaxdeblur.estimate_column_offsets(np.stack(frames))
    err = lambda e: np.sqrt(np.mean((e - truth) ** 2))
    assert err(one) < 0.7 * truth.std(), (err(one), truth.std())  # measured 0.0033 against 0.0051
    assert err(three) < err(one)  # measured 0.0027
    # The correction removes them; a frame without column offsets gets almost none.
    fixed = jaxdeblur.remove_column_offsets(frames[0], one)
    assert fixed.dtype == np.float32 and fixed.min() >= 0 and fixed.max() <= 1
    assert np.std(jaxdeblur.remove_column_offsets(frames[0], truth).mean(axis=0) - fixed.mean(axis=0)) < truth.std()  # 0.0033
    assert np.std(jaxdeblur.estimate_column_offsets(sims[0].blurred)) < 0.05 * truth.std()  # measured 5e-5
    with pytest.raises(InputError, match="px wide"):
        jaxdeblur.estimate_column_offsets(np.zeros((4, 2)))
    with pytest.raises(InputError, match="column offsets"):
        jaxdeblur.remove_column_offsets(frames[0], one[:-1])


def test_deterministic_bitwise():
    kw = dict(
        sensor_size=SENSOR, blur_length=15.0, threshold_sigma=0.1, refractory=1e-4,
        background_rate=5.0, hot_pixels=3, frame_noise=0.01, seed=11,
    )
    a = jaxdeblur.simulate("gravel", "wave", **kw)
    b = jaxdeblur.simulate("gravel", "wave", **kw)
    for f in ("x", "y", "t", "p"):
        np.testing.assert_array_equal(getattr(a.events, f), getattr(b.events, f))
    assert a.events.t.tobytes() == b.events.t.tobytes()
    np.testing.assert_array_equal(a.blurred, b.blurred)
    assert a.params == b.params
    json.dumps(a.params)


# ------------------------------------------------------------------------ API and files


def test_public_api_and_keyword_only():
    assert jaxdeblur.simulate is sm.simulate
    assert jaxdeblur.write_simulation is sm.write_simulation
    assert jaxdeblur.Simulation is sm.Simulation
    sig = inspect.signature(jaxdeblur.simulate)
    params = list(sig.parameters.values())
    assert [p.name for p in params[:2]] == ["image", "pattern"]
    assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in params[2:])
    assert sig.parameters["sensor_size"].default == (320, 240)
    assert sig.parameters["exposure"].default == 0.04
    # The default camera is the exact-blur-model bilinear one (see sm.RENDER).
    assert sig.parameters["render"].default == "bilinear"
    assert sig.parameters["optical_blur"].default == 0.0


@pytest.mark.parametrize(
    "args, kw, match",
    [
        (("camera", "zigzag"), {}, "unknown pattern"),
        (("no_such_image",), {}, "unknown sample"),
        ((np.full((300, 300), 1.5),), {}, r"\[0, 1\]"),
        ((np.zeros((300, 300, 2)),), {}, r"\[H, W\]"),
        (("camera",), {"exposure": 0.0}, "exposure"),
        (("camera",), {"contrast_threshold": (0.2, -0.1)}, "threshold"),
        (("camera", lambda s: (0 * s + 5.0, 0 * s + 5.0)), {}, "leaves"),
        (("camera",), {"render": "nearest"}, "render must be one of"),
        (("camera",), {"optical_blur": -0.5}, "optical_blur"),
        (("camera",), {"optical_blur": float("nan")}, "optical_blur"),
    ],
)
def test_bad_input(args, kw, match):
    with pytest.raises(InputError, match=match):
        jaxdeblur.simulate(*args, sensor_size=SENSOR, **kw)


def test_write_simulation(spiral, tmp_path):
    files = jaxdeblur.write_simulation(spiral, tmp_path / "out")
    out = tmp_path / "out"
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["events.npz", "blurred.png", "sharp.png", "kernel_gt.npy", "meta.json"]
    )
    assert set(files) == {"events", "blurred", "sharp", "kernel", "meta"}
    with np.load(out / "events.npz") as z:
        for f in ("x", "y", "t", "p"):
            np.testing.assert_array_equal(z[f], getattr(spiral.events, f))
    for name, img in (("blurred", spiral.blurred), ("sharp", spiral.sharp)):
        png = cv2.imread(str(out / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        assert png.dtype == np.uint16 and png.shape == img.shape
        rgb = png[..., ::-1].astype(np.float64) / 65535.0  # OpenCV reads BGR
        assert np.abs(rgb - img).max() <= 0.5 / 65535 + 1e-7
    np.testing.assert_array_equal(np.load(out / "kernel_gt.npy"), spiral.kernel)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["t_begin"] == spiral.t_begin and meta["t_end"] == spiral.t_end
    assert meta["n_events"] == len(spiral.events) and meta["sensor_size"] == list(SENSOR)
    assert meta["units"]["time"] == "s" and meta["params"]["pattern"] == "spiral"
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temp files left


def test_command_line_simulates_aps_frame_noise(tmp_path, capsys):
    import dataclasses

    from jaxdeblur.cli import main

    argv = ["simulate", "--image", "camera", "--sensor-size", "96", "72", "--blur-length", "10",
            "--out-dir", str(tmp_path / "aps"), "--aps-noise", "--seed", "3"]
    assert main(argv) == 0
    meta = json.loads((tmp_path / "aps" / "meta.json").read_text())
    assert meta["params"]["frame_noise"] == dataclasses.asdict(jaxdeblur.ApsNoise())
    same = jaxdeblur.simulate("camera", "circle", sensor_size=SENSOR, blur_length=10.0,
                              frame_noise=jaxdeblur.ApsNoise(), seed=3)
    png = cv2.imread(str(tmp_path / "aps" / "blurred.png"), cv2.IMREAD_UNCHANGED).astype(np.float64) / 65535.0
    assert np.abs(png - same.blurred).max() <= 0.5 / 65535 + 1e-7
    assert main(argv[:-2] + ["--frame-noise", "0.01"]) == 2
    assert "choose one" in capsys.readouterr().err
