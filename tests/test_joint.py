"""The joint trajectory refinement (`KernelConfig(trajectory="joint")`, `jaxdeblur._joint`):
the spline, its gradient against finite differences, `vmap` over frames, the control-point
rule, and on a simulated shake (a smooth path whose velocity reverses) a kernel closer to the
truth than the per-window route's."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdeblur as jd
from jaxdeblur._joint import (
    JOINT_MIN_GAIN, K_MAX, K_MIN, JointEvents, choose_control_points, control_preconditioner, fit_spline,
    joint_canvas, knot_times, refine_spline, refine_spline_jit, spline_basis, spline_loss, spline_positions, step_centre_times,
)
from jaxdeblur._estimate import KernelConfig, estimate_kernel, prepare_exposure

SENSOR = (128, 96)


def _shake(s):
    """Window centre (source px) of a smooth shake: two modes per axis, x reverses twice and
    y once over the exposure; about 22 px of path."""
    s = np.asarray(s, np.float64)
    cx = 256.0 + 5.0 * np.sin(2 * np.pi * 1.1 * s + 0.3) + 2.0 * np.sin(2 * np.pi * 0.4 * s)
    cy = 256.0 + 4.0 * np.sin(2 * np.pi * 0.7 * s + 1.0) + 1.5 * s
    return cx, cy


@pytest.fixture(scope="module")
def shake():
    return jd.simulate("camera", _shake, sensor_size=SENSOR, seed=3)


@pytest.fixture(scope="module")
def joint_estimate(shake):
    return estimate_kernel(shake.events, shake.t_begin, shake.t_end,
                           config=KernelConfig(trajectory="joint"))


def test_spline_basis_partition_and_fit():
    s = np.linspace(0.0, 1.0, 101)
    for k in (4, 7, 12):
        B = spline_basis(s, k)
        np.testing.assert_allclose(B.sum(1), 1.0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(spline_basis(jnp.asarray(s, jnp.float32), k)),
                                   B, atol=1e-6)
    # A cubic is reproduced exactly by any cubic spline; d(t_mid) = 0 by construction.
    t = 2.0 + 0.04 * s
    d = np.stack([3 * (s - 0.5) ** 3 - (s - 0.5), 2 * (s - 0.5) ** 2 - 0.5], 1)
    c = fit_spline(t, d, 6, 2.0, 2.04)
    np.testing.assert_allclose(spline_positions(c, s), d - d[50], atol=1e-9)
    assert np.allclose(spline_positions(c, np.array([0.5])), 0.0)
    kt = knot_times(6, 2.0, 2.04)
    assert kt.shape == (10,) and np.isclose(kt[3], 2.0) and np.isclose(kt[-4], 2.04)


def test_step_centre_times():
    # Pixel (1, 0): a run of three positive events, then one negative event with no other of
    # its polarity; pixel (0, 0): two positive events further apart than the gap. Given out of
    # order: the times come back in the input's order.
    x = np.array([1, 0, 1, 1, 1, 0])
    y = np.zeros(6, int)
    t = np.array([1.2, 1.1, 1.5, 1.0, 1.4, 5.0])
    p = np.array([1, 1, -1, 1, 1, 1])
    out = step_centre_times(x, y, t, p, sensor_width=2, gap=1.0)
    # The run's events move back half the interval before them (the first: the one after it);
    # isolated events keep their times.
    np.testing.assert_allclose(out, [1.1, 1.1, 1.5, 0.9, 1.3, 5.0], atol=1e-12)


def test_control_point_rule():
    line = np.tile([[100.0, 50.0]], (8, 1))
    assert choose_control_points(line, 500_000)[0] == K_MIN
    ang = np.radians(np.arange(8) * 45.0)  # 315 degrees of turning
    circle = np.stack([np.cos(ang), np.sin(ang)], 1)
    k, why = choose_control_points(circle, 500_000)
    assert k == 4 + 7 and why["limited_by"] == "turning" and np.isclose(why["turn_deg"], 315.0)
    k, why = choose_control_points(circle, 24_000)  # few events: fewer control points
    assert k == 6 and why["limited_by"] == "events"
    assert choose_control_points(circle, 1_000)[0] == K_MIN


def test_loss_gradient_matches_finite_differences(shake):
    config = KernelConfig(trajectory="joint")
    ex = prepare_exposure(shake.events, shake.t_begin, shake.t_end, config)
    t = np.linspace(shake.t_begin, shake.t_end, 201)
    truth = shake.displacement(t) - shake.displacement(np.array([t[100]]))
    c = jnp.asarray(fit_spline(t, truth, 8, shake.t_begin, shake.t_end), jnp.float32)
    canvas = joint_canvas(SENSOR, 20.0)

    def f(c, sigma):
        return spline_loss(c, ex.joint, sigma, canvas, fov_taper=8.0)

    f = jax.jit(f)
    sigma = jnp.float32(1.0)
    # Along a smooth direction of the control points (every event moves) and along sigma, off
    # the maximum (where the directional derivative is not small).
    direction = jnp.asarray(np.stack([np.sin(np.arange(8.0)), np.cos(np.arange(8.0))], 1),
                            jnp.float32)
    c = c + 0.7 * direction
    gc, gs = jax.grad(f, argnums=(0, 1))(c, sigma)
    assert abs(float(jnp.vdot(gc, direction))) > 0.05 * abs(float(f(c, sigma)))
    h = 0.05
    fd = (f(c + h * direction, sigma) - f(c - h * direction, sigma)) / (2 * h)
    np.testing.assert_allclose(float(jnp.vdot(gc, direction)), float(fd), rtol=0.05)
    h = 0.02
    fd_s = (f(c, sigma + h) - f(c, sigma - h)) / (2 * h)
    np.testing.assert_allclose(float(gs), float(fd_s), rtol=0.02)
    assert abs(float(gs)) > 0.1 * abs(float(f(c, sigma)))


def test_preconditioned_steps_move_the_events_one_px_rms():
    """`c = P v`: on steps of `v` whose control-point change has zero mean, the curvature of the
    events' squared displacement (the Gram matrix of the warp's spline weights, computed here
    in float64 numpy from the real events only) is `N I` to about 1 %, where it spans a factor
    of 300 to 10,000 in the control points."""
    rng = np.random.default_rng(0)
    n = 3000
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    for k in (5, 16):
        for s in (rng.uniform(0.0, 1.0, n), rng.uniform(0.0, 1.0, n) ** 1.5):  # even, uneven
            w = np.ones(n)
            w[rng.choice(n, 200, replace=False)] = 0.0  # padding: counts for nothing
            ev = JointEvents(f32(np.zeros(n)), f32(np.zeros(n)), f32(s), f32(w),
                             available=np.int32(n - 200))
            P = np.asarray(control_preconditioner(ev, k), np.float64)
            b = spline_basis(s[w > 0], k) - spline_basis(0.5, k)
            gram = b.T @ b
            normal = P.T @ np.ones(k)  # of the zero-mean steps, 1^T P v = 0
            steps = np.linalg.svd(np.eye(k) - np.outer(normal, normal) / (normal @ normal))[0][:, :k - 1]
            curv = np.linalg.eigvalsh(steps.T @ P.T @ gram @ P @ steps / (n - 200))
            assert 0.97 < curv.min() and curv.max() < 1.001, curv  # measured 0.987 to 1.000
            spread = np.linalg.eigvalsh(gram)[1:]  # without the common offset's zero
            assert spread.max() / spread.min() > 300  # measured 364 to 10,589


def test_refine_under_vmap_matches_single(shake):
    config = KernelConfig(trajectory="joint")
    ex = prepare_exposure(shake.events, shake.t_begin, shake.t_end, config)
    t = np.linspace(shake.t_begin, shake.t_end, 201)
    truth = shake.displacement(t) - shake.displacement(np.array([t[100]]))
    c0 = fit_spline(t, truth, 6, shake.t_begin, shake.t_end)
    starts = jnp.asarray(np.stack([c0, c0 + np.array([[0.3, -0.2]]) * np.arange(6)[:, None] / 5]),
                         jnp.float32)
    canvas = joint_canvas(SENSOR, 20.0)
    kw = dict(fov_taper=8.0, sigmas=(1.0,), max_steps=8)
    evs = jax.tree.map(lambda a: jnp.stack([a, a]), ex.joint)
    batched = jax.jit(jax.vmap(lambda c, e: refine_spline(c, e, canvas, **kw)))(starts, evs)
    # The trajectory where the events are: an end control point moves only the exposure's last
    # few events, so float32 sums in another order under vmap move it by up to 0.02 px while
    # the events move by about 1e-3 px.
    s = np.asarray(ex.joint.s, np.float64)[np.asarray(ex.joint.w) > 0]
    for i in range(2):
        single = refine_spline_jit(starts[i], ex.joint, canvas, **kw)
        moved = [spline_positions(np.asarray(c, np.float64), s) for c in (batched[0][i], single[0])]
        np.testing.assert_allclose(moved[0], moved[1], rtol=0, atol=5e-3)  # measured 1.2e-3 px
        np.testing.assert_allclose(float(batched[2][i]), float(single[2]), rtol=1e-4)
        assert float(single[2]) <= float(single[1])  # the fit never loses contrast


def test_joint_beats_paper_on_shake(shake, joint_estimate):
    est = joint_estimate
    fit = est.joint
    assert fit is not None and fit.kept and fit.contrast_fit > fit.contrast_start
    assert fit.control_points.shape == (fit.n_control, 2)
    assert K_MIN <= fit.n_control <= K_MAX
    # The kernel is the fitted spline's, sampled over the exposure.
    np.testing.assert_allclose(est.trajectory.displacements, fit.positions(est.trajectory.times),
                               atol=1e-9)
    np.testing.assert_allclose(est.kernel, jd.rasterise_kernel(est.trajectory.displacements))
    ncc_joint = jd.kernel_ncc(est.kernel, shake.kernel)
    ncc_paper = jd.kernel_ncc(fit.start_kernel, shake.kernel)
    blurred, sharp = shake.blurred, shake.sharp
    psnr = {name: jd.psnr(sharp, np.asarray(jd.deconvolve(blurred, k, method="cho")))
            for name, k in (("joint", est.kernel), ("paper", fit.start_kernel),
                            ("truth", shake.kernel))}
    assert ncc_joint > ncc_paper + 0.02, (ncc_joint, ncc_paper)
    assert psnr["joint"] > psnr["paper"] + 0.5, psnr
    rep = est.to_report()["joint"]
    assert rep["n_control"] == fit.n_control and len(rep["control_points_px"]) == fit.n_control
    assert len(rep["knot_times_s"]) == fit.n_control + 4
    assert rep["contrast_fit"] > rep["contrast_start"]
    # The ideal pixel's fit also wins on its events read as a lagging pixel's.
    assert rep["lag_check_gain"] == fit.lag_check_gain > 0  # measured +0.0096


def test_a_lagging_pixels_fit_is_refused_on_the_lag_corrected_reading(shake, joint_estimate):
    """The same shake seen through a 200 Hz photoreceptor: the whole-exposure image of the raw
    times is sharpest on a path off the truth (the fit gains 20 % of contrast there), on the
    run-start reading of the same events the fit loses to its start: the per-window route's
    kernel is kept."""
    lagging = jd.simulate("camera", _shake, sensor_size=SENSOR, seed=3, photoreceptor_hz=200.0)
    # Padded to the ideal scene's window length: the same compiled estimator.
    pad = prepare_exposure(shake.events, shake.t_begin, shake.t_end, KernelConfig()).windows.x.shape[1]
    est = estimate_kernel(lagging.events, lagging.t_begin, lagging.t_end,
                          config=KernelConfig(trajectory="joint"), min_length=pad)
    fit = est.joint
    assert fit.contrast_fit > fit.contrast_start * (1 + JOINT_MIN_GAIN)  # measured +20 %
    assert fit.lag_check_gain < 0 and not fit.kept  # measured -0.068
    np.testing.assert_array_equal(est.kernel, fit.start_kernel)
    np.testing.assert_array_equal(fit.control_points, fit.start_control_points)


def test_config_and_cli_route():
    with pytest.raises(ValueError, match="trajectory"):
        KernelConfig(trajectory="spline")
    from jaxdeblur.cli import build_parser

    for cmd in ("kernel", "deblur"):
        args = build_parser().parse_args([cmd, "--events", "e.npz", "--exposure", "0", "1",
                                          "--trajectory", "joint"])
        assert args.trajectory == "joint"
        args = build_parser().parse_args([cmd, "--events", "e.npz", "--exposure", "0", "1"])
        assert args.trajectory == "paper"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["kernel", "--trajectory", "spline"])


def test_cli_deblur_joint_writes_the_spline_into_the_report(shake, tmp_path, capsys):
    import json

    from jaxdeblur.cli import main
    from jaxdeblur.io import write_events, write_image

    write_events(tmp_path / "events.h5", shake.events)  # DSEC layout: microseconds
    write_image(tmp_path / "blurred.npy", shake.blurred)
    t0, t1 = shake.t_begin * 1e6, shake.t_end * 1e6
    code = main(["deblur", "--events", str(tmp_path / "events.h5"), "--frame",
                 str(tmp_path / "blurred.npy"), "--exposure", str(t0), str(t1), "--out",
                 str(tmp_path / "out.npy"), "--report", str(tmp_path / "r.json"), "--figure",
                 str(tmp_path / "f.png"), "--deconv", "wiener", "--trajectory", "joint"])
    assert code == 0, capsys.readouterr().err
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["parameters"]["trajectory"] == "joint"
    joint = report["kernel"]["joint"]
    assert joint["kept"] and joint["contrast_fit"] > 1.1 * joint["contrast_start"] and joint["lag_check_gain"] > 0
    assert K_MIN <= joint["n_control"] <= K_MAX
    assert len(joint["control_points_px"]) == joint["n_control"]
    assert joint["control_reason"]["limited_by"] in ("turning", "events", "bound")
    # The report's trajectory is the spline's, 0 at mid-exposure.
    times = np.asarray(report["trajectory"]["times_s"])
    disp = np.asarray(report["trajectory"]["displacements_px"])
    s = (times - times[0]) / (times[-1] - times[0])
    np.testing.assert_allclose(disp, spline_positions(np.asarray(joint["control_points_px"]), s),
                               atol=1e-6)
    assert (tmp_path / "f.png").stat().st_size > 10_000
