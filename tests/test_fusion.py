"""Frame fusion: sequence simulator, inter-frame motion from events, SIFT/ECC fusion and its gate."""

import dataclasses
import inspect

import numpy as np
import pytest
import scipy.ndimage as ndi
import scipy.signal

import jaxdeblur
from jaxdeblur import InputError
from jaxdeblur import _simulate as sm
from jaxdeblur import fusion
from jaxdeblur._deconv import deconvolve
from jaxdeblur._estimate import KernelConfig
from helpers.checks import psnr64

SENSOR = (160, 120)  # (width, height)
BLUR = 20.0  # px per exposure


def _overlap(a, b, shift):
    """Views of `a` and `b` where `b[y + dy, x + dx] = a[y, x]` for an integer `shift`."""
    dx, dy = (int(v) for v in shift)
    h, w = a.shape[:2]
    src = a[max(0, -dy) : h - max(0, dy), max(0, -dx) : w - max(0, dx)]
    dst = b[max(0, dy) : h - max(0, -dy), max(0, dx) : w - max(0, -dx)]
    return src, dst


def _stretched(kernel, s, angle=0.0):
    """The kernel scaled by `s` (and rotated by `angle` rad) about its centre: a wrong kernel."""
    r = kernel.shape[0] // 2
    R = int(np.ceil(r * max(s, 1.0)))
    yy, xx = np.mgrid[-R : R + 1, -R : R + 1].astype(np.float64)
    c, sn = np.cos(angle), np.sin(angle)
    xs, ys = (c * xx + sn * yy) / s + r, (-sn * xx + c * yy) / s + r
    out = np.maximum(ndi.map_coordinates(kernel.astype(np.float64), [ys, xs], order=1), 0.0)
    return (out / out.sum()).astype(np.float32)


@pytest.fixture(scope="module")
def seq():
    # 3 frames, 40 ms exposures every 50 ms (10 ms gaps), drift along x plus a wave along y.
    return jaxdeblur.simulate_sequence("camera", "wave", n_frames=3, sensor_size=SENSOR,
                                       blur_length=BLUR)


@pytest.fixture(scope="module")
def restored(seq):
    # Restorations with the TRUE kernels (the fusion tests must not depend on the estimator).
    return seq, [np.asarray(deconvolve(f.blurred, f.kernel)) for f in seq.frames]


# ------------------------------------------------------------------- sequence simulator


def test_sequence_frames_timing_and_blur_model(seq):
    assert len(seq) == 3 and seq.params["gap"] == pytest.approx(0.01)
    for i, f in enumerate(seq.frames):
        assert f.t_begin == pytest.approx(0.05 * i) and f.t_end == pytest.approx(0.05 * i + 0.04)
        k = f.kernel
        assert k.dtype == np.float32 and k.shape[0] % 2 == 1 and abs(float(k.sum()) - 1) < 1e-6
        r = k.shape[0] // 2
        pred = scipy.signal.convolve2d(f.sharp, k, mode="same")
        assert psnr64(pred[r:-r, r:-r], f.blurred[r:-r, r:-r]) >= 50.0  # exact up to rounding
        assert psnr64(f.sharp[r:-r, r:-r], f.blurred[r:-r, r:-r]) < 35.0  # and a real blur
        # The kernel is the time density of the frame's own trajectory, centred on its middle.
        d = f.trajectory
        wts = np.ones(len(d))
        wts[[0, -1]] = 0.5
        yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
        np.testing.assert_allclose(
            [(k * xx).sum(), (k * yy).sum()], (wts[:, None] * d).sum(0) / wts.sum(), atol=1e-5
        )
        np.testing.assert_allclose(f.trajectory_times[[0, -1]], [f.t_begin, f.t_end], atol=1e-12)
        np.testing.assert_array_equal(seq.frame_at(f.t_mid), f.sharp)
        np.testing.assert_allclose(seq.displacement(f.trajectory_times, f.t_mid), d, atol=1e-9)
    # Wave: every exposure has the same path length.
    np.testing.assert_allclose(seq.params["blur_lengths"], BLUR, rtol=1e-3)


def test_sequence_sharp_frames_differ_by_true_shift(seq):
    for i, j in ((0, 1), (1, 2), (0, 2), (2, 0)):
        shift = seq.shift(i, j)
        np.testing.assert_allclose(shift, np.round(shift), atol=1e-9)  # pixel-aligned crops
        np.testing.assert_allclose(
            shift, seq.displacement(seq.frames[j].t_mid, seq.frames[i].t_mid), atol=1e-12
        )
        src, dst = _overlap(seq.frames[i].sharp, seq.frames[j].sharp, np.round(shift))
        np.testing.assert_array_equal(dst, src)
    # The wave drifts 1 unit per exposure along x, scaled so an exposure's path is BLUR px long;
    # the content moves against the window; each mid-exposure crop is rounded (<= 0.5 px).
    pos, _ = sm.unit_shape("wave", np.linspace(0.0, 1.0, 20001))
    drift = BLUR / np.sum(np.hypot(*np.diff(pos, axis=0).T))  # px per exposure
    assert abs(seq.shift(0, 1)[0] - (-1.25 * drift)) <= 1.0
    np.testing.assert_allclose(seq.shift(0, 2), seq.shift(0, 1) + seq.shift(1, 2), atol=1e-9)


def test_sequence_events_span_the_gaps_and_integrate_the_log_change(seq):
    ev = seq.events
    assert ev.t[0] >= seq.params["t_sim_begin"] and ev.t[-1] <= seq.params["t_sim_end"]
    for a, b in zip(seq.frames[:-1], seq.frames[1:]):
        assert len(ev.time_slice(a.t_end, b.t_begin)) > 1000  # events in every gap
    # One continuous ESIM run: from the first sub-frame (where every reference level is the
    # pixel's log intensity) to frame 1's mid-exposure, across the first gap, the signed event
    # count times C is the log-intensity change of every pixel to within one threshold.
    t1, t2 = seq.params["t_sim_begin"], seq.frames[1].t_mid
    keep = ev.t <= t2
    w, h = SENSOR
    net = np.zeros((h, w))
    np.add.at(net, (ev.y[keep], ev.x[keep]), ev.p[keep].astype(np.float64))
    dlog = np.log(seq.frame_at(t2).astype(np.float64) + sm.LOG_EPS) - np.log(
        seq.frame_at(t1).astype(np.float64) + sm.LOG_EPS
    )
    assert np.max(np.abs(0.2 * net - dlog)) < 0.2 + 1e-4
    assert np.max(np.abs(dlog)) > 5 * 0.2  # and the change spans many thresholds


def test_sequence_velocity_is_continuous_derivative(seq):
    lo, hi = seq.params["t_sim_begin"], seq.params["t_sim_end"]
    t = np.linspace(lo + 1e-4, hi - 1e-4, 3001)
    v = seq.velocity(t)
    eps = 1e-7
    fd = (seq.displacement(t + eps, 0.0) - seq.displacement(t - eps, 0.0)) / (2 * eps)
    np.testing.assert_allclose(fd, v, atol=1e-4 * np.max(np.abs(v)))
    # No jump at the exposure ends (the sub-pixel re-alignment in the gaps is a smoothstep).
    for f in seq.frames:
        for te in (f.t_begin, f.t_end):
            if lo < te - 1e-6 and te + 1e-6 < hi:
                np.testing.assert_allclose(seq.velocity(te - 1e-6), seq.velocity(te + 1e-6),
                                           atol=0.01 * np.max(np.abs(v)))


def test_one_frame_sequence_equals_simulate():
    kw = dict(sensor_size=(64, 48), blur_length=12.0, exposure=0.02, seed=4)
    one = jaxdeblur.simulate("camera", "circle", **kw)
    q = jaxdeblur.simulate_sequence("camera", "circle", n_frames=1, frame_interval=0.03, **kw)
    f = q.frames[0]
    np.testing.assert_allclose(f.blurred, one.blurred, atol=1e-6)
    np.testing.assert_array_equal(f.sharp, one.sharp)
    np.testing.assert_allclose(f.kernel, one.kernel, atol=1e-7)
    assert abs(len(q.events) - len(one.events)) <= 1e-3 * len(one.events)
    np.testing.assert_allclose(q.events.t[:1000], one.events.t[:1000], atol=1e-9)


def test_sequence_deterministic_noise_and_bad_input():
    kw = dict(n_frames=2, sensor_size=(48, 36), blur_length=8.0, frame_noise=0.01,
              background_rate=1.0, seed=7)
    a = jaxdeblur.simulate_sequence("camera", "line", **kw)
    b = jaxdeblur.simulate_sequence("camera", "line", **kw)
    np.testing.assert_array_equal(a.events.t, b.events.t)
    for fa, fb in zip(a.frames, b.frames):
        np.testing.assert_array_equal(fa.blurred, fb.blurred)
    # Noise is drawn per frame (two frames, two different noise fields).
    n0 = a.frames[0].blurred - scipy.signal.convolve2d(a.frames[0].sharp, a.frames[0].kernel, "same")
    n1 = a.frames[1].blurred - scipy.signal.convolve2d(a.frames[1].sharp, a.frames[1].kernel, "same")
    assert 0.005 < np.std(n0[6:-6, 6:-6]) < 0.015
    assert abs(np.corrcoef(n0[6:-6, 6:-6].ravel(), n1[6:-6, 6:-6].ravel())[0, 1]) < 0.1
    with pytest.raises(InputError, match="frame_interval"):
        jaxdeblur.simulate_sequence("camera", n_frames=2, exposure=0.04, frame_interval=0.04)
    with pytest.raises(InputError, match="n_frames"):
        jaxdeblur.simulate_sequence("camera", n_frames=0)
    with pytest.raises(InputError, match="simulate_sequence: exposure"):
        jaxdeblur.simulate_sequence("camera", exposure=-1.0)
    sig = inspect.signature(jaxdeblur.simulate_sequence)
    assert all(p.kind is p.KEYWORD_ONLY for n, p in sig.parameters.items() if n not in ("image", "pattern"))


# -------------------------------------------------------------------- inter-frame motion


@pytest.fixture(scope="module")
def motion(seq):
    cfg = KernelConfig(max_events=4096)  # one padded length: one compile for both spans
    return [
        fusion.interframe_motion(seq.events, seq.frames[i].t_mid, seq.frames[i + 1].t_mid, config=cfg)
        for i in range(2)
    ]


def test_interframe_shift_matches_true_shift(seq, motion):
    for i, m in enumerate(motion):
        # 50 ms in 5 ms windows, plus one on each side (the events reach past both ends).
        assert len(m.window_times) == 12 and m.motion and m.refined
        assert all(r in ("successful", "max_steps_reached", "re_solved") for r in m.result_names)
        true = seq.shift(i, i + 1)
        err = np.hypot(*(np.asarray(m.shift) - true))
        # ~21 px of motion. Measured here 0.07 and 0.17 px. Held out (other images and seed,
        # default config; benchmarks/results/fusion_shifts_160x120*.md): at most 0.32 and
        # 0.18 px in two runs, except where the per-window estimator failed (motion test
        # "still", or a scene with few events: 3.6 to 62 px, the previous method too); on
        # the tuned sequences at most 0.73 px (a brick texture's circle).
        assert err < 0.5, (m.shift, true)
        # The span refinement is what makes it accurate: the per-window estimate alone was
        # 0.43 and 1.18 px off here.
        assert err < 0.5 * np.hypot(*(np.asarray(m.initial_shift) - true))
        # The velocity samples follow the true velocity (px/s) at the window centres
        # (measured: median error 2.4 and 3.6 % of the speed; before the span refinement
        # 6 to 13 % against the window means).
        v_true = seq.velocity(m.window_times)
        speed = np.median(np.linalg.norm(v_true, axis=1))
        assert np.median(np.linalg.norm(m.velocities - v_true, axis=1)) < 0.08 * speed
    # Composition across frames, and the reverse direction is the negative.
    steps = motion
    np.testing.assert_allclose(fusion.neighbour_shift(steps, 0, 2),
                               np.add(steps[0].shift, steps[1].shift))
    np.testing.assert_allclose(fusion.neighbour_shift(steps, 2, 0),
                               -np.add(steps[0].shift, steps[1].shift))
    back = fusion.interframe_shift(seq.events, seq.frames[1].t_mid, seq.frames[0].t_mid,
                                   config=KernelConfig(max_events=4096))
    np.testing.assert_allclose(back, -np.asarray(motion[0].shift), atol=1e-9)


def test_interframe_bad_input(seq):
    with pytest.raises(InputError, match="distinct"):
        fusion.interframe_shift(seq.events, 0.02, 0.02)
    with pytest.raises(InputError, match="not inside"):
        fusion.interframe_shift(seq.events, 0.02, 5.0)


# ---------------------------------------------------------------------------------- fuse


def test_fusing_good_neighbours_improves_psnr(restored):
    q, R = restored
    ref, sharp = R[1], q.frames[1].sharp
    # Event predictions are never exact: offset the true shifts by 2 px.
    shifts = [np.add(q.shift(0, 1), (2.0, -1.0)), np.add(q.shift(2, 1), (-1.5, 1.5))]
    res = fusion.fuse(ref, [R[0], R[2]], shifts)
    assert res.used == (0, 1), [r.reason for r in res.neighbours]
    gain = psnr64(res.image, sharp) - psnr64(ref, sharp)
    assert gain > 0.5, gain  # measured +0.75 dB (the paper's fusion on these frames loses)
    for r, j in zip(res.neighbours, (0, 2)):
        assert r.reason == "used" and r.inliers >= 10
        # The final homography's translation is the true shift (to 0.2 px), not the offset
        # prediction: the alignment comes from the images, the events only centre the search.
        np.testing.assert_allclose(r.measured_shift, q.shift(j, 1), atol=0.2)
        assert r.homography.shape == (3, 3) and r.refinement < 3.0
    # Pixels seen by all three frames average three; the others fewer. The reference weighs
    # `reference_weight` (default 2), each used neighbour 1: the neighbours' sum recovered
    # from the result does not depend on that weight.
    assert res.count.max() == 3 and res.count.min() >= 1 and (res.count < 3).any()
    plain = fusion.fuse(ref, [R[0], R[2]], shifts, config=fusion.FusionConfig(reference_weight=1.0))
    inner = (res.count == 3) & (res.image > 0.01) & (res.image < 0.99)  # not clipped
    sum2 = res.image * (res.count + 1.0) - 2.0 * ref
    sum1 = plain.image * res.count - ref
    np.testing.assert_allclose(sum2[inner], sum1[inner], atol=2e-5)
    assert 0.0 < np.mean(np.abs(res.image - plain.image)[inner])
    # Determinism (RANSAC is seeded).
    again = fusion.fuse(ref, [R[0], R[2]], shifts)
    np.testing.assert_array_equal(again.image, res.image)


def test_paper_alignment_alone_is_not_accurate_enough(restored):
    # Documented in fusion.py: SIFT homographies without the ECC refinement are off by up to
    # a pixel at the frame corners; the refined ones are closer (measured on these frames:
    # worst corner 0.68 / 0.23 px SIFT only, 0.20 / 0.13 px refined; PSNR 35.23 against 35.78 dB).
    q, R = restored
    ref, sharp = R[1], q.frames[1].sharp
    shifts = [q.shift(0, 1), q.shift(2, 1)]
    paper = fusion.fuse(ref, [R[0], R[2]], shifts,
                        config=fusion.FusionConfig(refine=False, gate=False, reference_weight=1.0))
    ours = fusion.fuse(ref, [R[0], R[2]], shifts, config=fusion.FusionConfig(gate=False, reference_weight=1.0))
    h, w = ref.shape
    pts = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], np.float64)

    def worst(H, j):  # largest distance from the true (integer) shift at the frame corners, px
        return np.max(np.hypot(*(fusion.apply_homography(H, pts) - pts - q.shift(j, 1)).T))

    for rp, ro, j in zip(paper.neighbours, ours.neighbours, (0, 2)):
        assert np.isnan(rp.refinement) and rp.refined_homography is None
        assert worst(ro.refined_homography, j) < 0.3
        assert worst(ro.refined_homography, j) < 0.6 * worst(rp.homography, j)
    assert psnr64(ours.image, sharp) > psnr64(paper.image, sharp) + 0.3  # measured +0.55 dB


@pytest.fixture(scope="module")
def bad_neighbours(restored):
    q, R = restored
    f = q.frames[2]
    good = R[2]
    return {
        # Kernel 20 % too long: severe ringing (SIFT and ECC alignment break down).
        "severe ringing": np.asarray(deconvolve(f.blurred, _stretched(f.kernel, 1.2))),
        # Aligned fine, but with edge halos / amplified noise the reference does not have.
        "ringing halos": np.clip(good + (good - ndi.gaussian_filter(good, 1.0)), 0, 1),
        "amplified noise": np.clip(
            good + np.random.default_rng(1).normal(0.0, 0.02, good.shape), 0, 1
        ).astype(np.float32),
        "wrong kernel": np.asarray(deconvolve(f.blurred, _stretched(f.kernel, 1.0, np.pi / 2))),
        "not deblurred": f.blurred,
        "garbage": np.random.default_rng(0).random(R[1].shape).astype(np.float32),
    }


@pytest.mark.parametrize(
    "name, reason",
    [("severe ringing", "the ECC-refined homography misses the SIFT inliers"),
     ("ringing halos", "total variation"), ("amplified noise", "total variation"),
     ("wrong kernel", "too few RANSAC inliers"),
     ("not deblurred", "too few SIFT matches within 10 px of the event prediction"),
     ("garbage", "too few")],  # SIFT matches or RANSAC inliers, by chance
)
def test_gate_rejects_bad_neighbour_and_keeps_unfused(restored, bad_neighbours, name, reason):
    q, R = restored
    ref, sharp = R[1], q.frames[1].sharp
    bad = bad_neighbours[name]
    shift = q.shift(2, 1)
    # Naive fusion (no gate, as in the paper) would make the frame worse ...
    naive = fusion.fuse(ref, [bad], [shift], config=fusion.FusionConfig(gate=False, reference_weight=1.0))
    if naive.used:
        assert psnr64(naive.image, sharp) < psnr64(ref, sharp) - 0.3
    # ... the gate keeps the unfused frame, and says why.
    res = fusion.fuse(ref, [bad], [shift])
    assert res.used == () and not res.neighbours[0].used
    assert res.neighbours[0].reason != "used" and reason in res.neighbours[0].reason
    np.testing.assert_array_equal(res.image, ref)
    assert (res.count == 1).all()
    # Beside a good neighbour, only the bad one is dropped.
    both = fusion.fuse(ref, [R[0], bad], [q.shift(0, 1), shift])
    assert both.used == (0,)
    assert psnr64(both.image, sharp) > psnr64(ref, sharp)


def test_singular_homography_is_refused_not_raised(restored, monkeypatch):
    """RANSAC can return a rank-deficient homography from degenerate (collinear) matches;
    `fuse` inverted it for the ECC start and raised `LinAlgError` (found by
    `benchmarks/fusion.py --gate`). The neighbour is now refused with the reason."""
    import cv2

    q, R = restored
    singular = np.array([[1.0, 0.0, 2.0], [1.0, 0.0, 2.0], [0.0, 0.0, 1.0]])

    def find_homography(src, dst, *args, **kwargs):
        return singular, np.ones((len(src), 1), np.uint8)

    monkeypatch.setattr(cv2, "findHomography", find_homography)
    for gate in (True, False):
        res = fusion.fuse(R[1], [R[2]], [q.shift(2, 1)], config=fusion.FusionConfig(gate=gate))
        assert res.used == () and res.neighbours[0].reason == "RANSAC's homography is singular (degenerate matches)"
        np.testing.assert_array_equal(res.image, R[1])


def test_gate_rejects_a_wrong_prediction(restored):
    q, R = restored
    wrong = np.add(q.shift(2, 1), (30.0, 0.0))
    res = fusion.fuse(R[1], [R[2]], [wrong])
    assert res.used == ()
    assert res.neighbours[0].reason.startswith(("too few", "homography translation"))


def test_fuse_colour_and_report(restored):
    q, R = restored
    # Colour frames are aligned on their luminance and averaged per channel.
    ref = np.repeat(R[1][..., None], 3, axis=2)
    nb = np.repeat(R[2][..., None], 3, axis=2)
    res = fusion.fuse(ref, [nb], [q.shift(2, 1)])
    grey = fusion.fuse(R[1], [R[2]], [q.shift(2, 1)])
    assert res.image.shape == ref.shape and res.used == (0,)
    np.testing.assert_allclose(res.image[..., 1], grey.image, atol=2e-3)
    rep = res.to_report()
    assert rep["used"] == [0] and rep["neighbours"][0]["reason"] == "used"
    assert len(rep["neighbours"][0]["refined_homography"]) == 3
    assert set(res.timings) >= {"sift", "match", "homography", "refine", "warp", "gate", "total"}


def test_fuse_bad_input(restored):
    _, R = restored
    with pytest.raises(InputError, match="predicted shifts"):
        fusion.fuse(R[1], [R[0]], [])
    with pytest.raises(InputError, match="shape"):
        fusion.fuse(R[1], [R[0][:50]], [(0, 0)])
    with pytest.raises(InputError, match="NaN"):
        fusion.fuse(np.full_like(R[1], np.nan), [R[0]], [(0, 0)])
    empty = fusion.fuse(R[1], [], [])
    np.testing.assert_array_equal(empty.image, R[1])
    sig = inspect.signature(fusion.fuse)
    assert all(p.kind is p.KEYWORD_ONLY for n, p in sig.parameters.items()
               if n not in ("reference", "neighbours", "predicted_shifts"))


@pytest.fixture(scope="module")
def fused_sequence(restored):
    q, R = restored
    return fusion.fuse_sequence(R, [f.t_mid for f in q.frames], q.events, k=1,
                                config=KernelConfig(max_events=4096))


def test_fuse_sequence_end_to_end(restored, fused_sequence):
    # Restored frames + events -> the k = 1 neighbours of every frame, shifts from the events.
    q, R = restored
    out = fused_sequence
    assert [r.neighbour_frames for r in out] == [(1,), (0, 2), (1,)]
    for i, r in enumerate(out):
        sharp = q.frames[i].sharp
        assert psnr64(r.image, sharp) >= psnr64(R[i], sharp) - 0.2
    assert out[1].used == (0, 1)
    assert psnr64(out[1].image, q.frames[1].sharp) > psnr64(R[1], q.frames[1].sharp) + 0.5
    rep = out[1].to_report()
    assert rep["neighbour_frames"] == [0, 2] and rep["used_frames"] == [0, 2]


def test_fuse_frame_from_its_window_equals_the_whole_sequence(restored, fused_sequence):
    # Streaming: frame i fused from a rolling window (its k = 1 neighbours and the events from
    # the window's first exposure start to its last exposure end) is the sequence's result.
    q, R = restored
    mids = [f.t_mid for f in q.frames]
    cache = {}
    for i, (a, b) in ((0, (0, 2)), (2, (1, 3))):
        ev = q.events.time_slice(q.frames[a].t_begin, q.frames[b - 1].t_end)
        assert len(ev) < len(q.events)
        res = fusion.fuse_frame(i - a, R[a:b], mids[a:b], ev, k=1,
                                config=KernelConfig(max_events=4096), motions=cache, frame_offset=a)
        want = fused_sequence[i]
        assert res.neighbour_frames == want.neighbour_frames and res.used == want.used
        np.testing.assert_array_equal(res.image, want.image)
        np.testing.assert_array_equal(res.count, want.count)
        for r, w in zip(res.neighbours, want.neighbours):
            assert r.predicted_shift == w.predicted_shift and r.reason == w.reason
    # The cache holds each consecutive pair once (keyed by its mid-exposure times), so the
    # rolling loop estimates every pair once; a cached entry is used as given.
    assert sorted(cache) == [(mids[0], mids[1]), (mids[1], mids[2])]
    fake = dataclasses.replace(cache[(mids[0], mids[1])], shift=(0.0, 0.0))
    cache[(mids[0], mids[1])] = fake
    res = fusion.fuse_frame(0, R[:2], mids[:2], q.events, k=1, motions=cache)
    assert res.neighbours[0].predicted_shift == (0.0, 0.0)
    with pytest.raises(InputError, match="index"):
        fusion.fuse_frame(2, R[:2], mids[:2], q.events)
    with pytest.raises(InputError, match="skip"):
        fusion.fuse_frame(0, R[:2], mids[:2], q.events, skip=[False])


def test_fusion_config_defaults_and_frozen():
    # The gate's settings are one frozen value with the documented defaults.
    want = {"radius": 10.0, "min_inliers": 10, "max_reprojection_error": 1.5,
            "max_prediction_error": None, "max_refinement": 2.0, "min_overlap": 0.25,
            "tv_range": (0.95, 1.05), "max_difference": 0.55, "consensus": 1.6, "ratio": 0.8,
            "ransac_threshold": 2.0, "refine": True, "gate": True, "reference_weight": 2.0,
            "seed": 0}
    cfg = jaxdeblur.FusionConfig()
    assert {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)} == want
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.radius = 5.0
    assert inspect.signature(fusion.fuse).parameters["config"].default == cfg


def test_public_names():
    for name in ("simulate_sequence", "SimulatedSequence", "fuse", "FusionResult",
                 "FusionConfig", "interframe_shift"):
        assert hasattr(jaxdeblur, name), name
    assert dataclasses.is_dataclass(fusion.NeighbourReport)


def test_fuse_sequence_leaves_out_frames_the_events_do_not_connect(restored):
    q, R = restored
    # Events only to just past frame 1's mid-exposure (one 5 ms window, so the pair 0-1 keeps
    # its padding: the same compiled shapes): frame 2 cannot be connected to the others.
    ev = q.events.time_slice(q.events.t[0], q.frames[1].t_mid + 6e-3)
    mids = [f.t_mid for f in q.frames]
    steps = fusion.sequence_shifts(ev, mids, config=KernelConfig(max_events=4096))
    assert steps[0] is not None and steps[1] is None
    assert fusion.neighbour_shift(steps, 2, 0) is None
    # Frame 0 is also kept out as a neighbour (skip), but still fused onto.
    out = fusion.fuse_sequence(R, mids, ev, k=1, config=KernelConfig(max_events=4096),
                               skip=[True, False, False])
    assert [r.neighbour_frames for r in out] == [(1,), (), ()]
    np.testing.assert_array_equal(out[2].image, R[2])
    np.testing.assert_array_equal(out[1].image, R[1])
