"""Spatially varying blur: the rotation and affine motion models, the rotational-shake
simulator, kernel fields and their patch-wise deconvolution, model selection."""

import numpy as np
import pytest
from scipy.signal import convolve2d

import jaxdeblur as jd
from jaxdeblur._deconv._field import deconvolve_field, patch_layout
from jaxdeblur._errors import InputError
from jaxdeblur._field import KernelField, blur_field, hat_weights, pad_kernels, refine_paths, region_centres
from jaxdeblur._motion import Affine, Rotation
from jaxdeblur._select import MOTIONS, check_intrinsics, motion_model
from jaxdeblur._simulate_rotation import default_intrinsics, rotated_points, simulate_rotation
from helpers.calibration import write_dv_calibration
from jaxdeblur import _joint, _solve
from jaxdeblur._estimate import flow_jacobians, parameter_trajectory

SIZE = (96, 72)


@pytest.fixture(scope="module")
def roll_scene():
    """A small turning camera: mostly roll, so the blur grows towards the corners."""
    return simulate_rotation("camera", sensor_size=SIZE, rotation_deg=(0.5, 0.5, 12.0),
                             path="linear", seed=3, intrinsics=(70.0, 70.0, 47.5, 35.5))


def true_field(sim, grid):
    centres = region_centres(SIZE, grid)
    ks = pad_kernels([sim.kernel_at(c) for c in centres.reshape(-1, 2)])
    return KernelField(ks.reshape(*centres.shape[:2], *ks.shape[1:]), centres, SIZE, model="true")


def test_rotation_flow_is_the_exact_rotation_to_first_order():
    """The model's displacement against the exact homography of a small rotation (0.2 degree
    per axis): the first-order error is ~angle^2, far below the displacement itself."""
    fx, fy, cx, cy = default_intrinsics((346, 260))
    model = Rotation(fx, fy, cx, cy)
    phi = np.radians([0.2, -0.15, 0.2])
    params = np.array([fx * phi[1], -fy * phi[0], model.radius * phi[2]], np.float32)
    points = np.array([[0.0, 0.0], [cx, cy], [345.0, 10.0], [100.0, 250.0]])
    exact = rotated_points(points, phi[None], (fx, fy, cx, cy))[0] - points
    ours = np.stack([np.asarray(model.displacement(params, p)) for p in points])
    assert np.abs(exact).max() > 1.0
    np.testing.assert_allclose(ours, exact, atol=0.02 * np.abs(exact).max())
    # warp moves an event at s back by s times its flow
    x, y = points[:, 0].astype(np.float32), points[:, 1].astype(np.float32)
    xw, yw = model.warp(params, x, y, np.full(4, 0.5, np.float32))
    np.testing.assert_allclose(np.stack([xw, yw], -1), points - 0.5 * ours, atol=1e-4)


@pytest.mark.parametrize("model", [Rotation(250.0, 240.0, 170.0, 130.0), Affine(170.0, 130.0)])
def test_displacement_curvature_marginalises_the_parameters(model):
    """The curvature in the displacement at a point is the inverse of the covariance the
    parameters' curvature implies there (numpy reference), and the displacement at the centre
    of a translation start is that translation."""
    rng = np.random.default_rng(0)
    a = rng.normal(size=(model.n_params, model.n_params))
    h = (a @ a.T + model.n_params * np.eye(model.n_params)).astype(np.float32)
    point = np.array([20.0, 200.0], np.float32)
    j = np.asarray(model.jacobian(point), np.float64)
    expected = np.linalg.inv(j @ np.linalg.inv(h.astype(np.float64)) @ j.T)
    got = np.asarray(model.displacement_curvature(np.zeros(model.n_params, np.float32), h, point))
    np.testing.assert_allclose(got, expected, rtol=1e-3)
    u = np.array([3.0, -2.0], np.float32)
    centre = np.array([170.0, 130.0], np.float32)
    np.testing.assert_allclose(model.displacement(model.from_translation(u), centre), u, atol=1e-5)


def test_hat_weights_are_a_partition_of_unity():
    centres = region_centres((100, 60), (4, 3))
    wx = hat_weights(np.arange(100), centres[0, :, 0])
    assert wx.shape == (4, 100) and wx.min() >= 0
    np.testing.assert_allclose(wx.sum(0), 1.0, atol=1e-12)
    assert wx[0, 0] == 1.0 and wx[-1, -1] == 1.0
    # every patch holds its region's weight support plus the margin
    length, starts = patch_layout(100, centres[0, :, 0], margin=5)
    for i, lo in enumerate(starts):
        support = np.nonzero(wx[i])[0]
        assert lo <= max(support[0] - 5, 0) and lo + length >= min(support[-1] + 5, 99)


def test_refine_paths_doubles_the_grid_until_neighbours_are_a_pixel_apart():
    """Paths that grow linearly across the frame (a roll's arc length grows with the radius):
    the grid is refined along x only, to the first grid whose neighbours are within 1 px, and
    the interpolated paths are the linear field's own, extended beyond the outer centres; it
    stops where a cell would be narrower than the paths' extent, and at the region cap."""
    size = (480, 60)
    s = np.linspace(-0.5, 0.5, 9)

    def paths_at(centres, slope=0.05):  # displacement along y growing with x
        x = centres[..., 0][..., None]
        return np.stack([np.zeros_like(x * s), slope * x * s], axis=-1)

    centres = region_centres(size, (3, 2))
    new_c, new_p = refine_paths(centres, paths_at(centres), size, 1.0, 400)
    assert new_p.shape[:2] == (2, 12)  # 3 -> 6 -> 12 along x; y never needs it
    np.testing.assert_allclose(new_p, paths_at(new_c), atol=1e-9)
    step = np.sqrt(np.mean(np.sum((new_p[:, 1:] - new_p[:, :-1]) ** 2, -1), -1)).max()
    assert step <= 1.0
    _, capped = refine_paths(centres, paths_at(centres), size, 1.0, 10)
    assert capped.shape[:2] == (2, 3)
    _, wide = refine_paths(centres, paths_at(centres, 0.8), size, 1.0, 400)  # kernels ~380 px
    assert wide.shape[:2] == (2, 3)


def test_blur_field_of_one_kernel_is_a_convolution():
    rng = np.random.default_rng(1)
    sharp = rng.uniform(size=(40, 50))
    k = rng.uniform(size=(5, 5))
    k /= k.sum()
    field = KernelField(np.broadcast_to(k, (3, 2, 5, 5)).astype(np.float32), region_centres((50, 40), (2, 3)),
                        (50, 40), model="true")
    np.testing.assert_allclose(blur_field(sharp, field), convolve2d(sharp, k, "same"), atol=1e-6)


def test_filter_flow_operator_is_the_filter_flow_on_the_frame_and_its_adjoint():
    """`FieldBlur` (the patches cut and added back one axis at a time, none reaching past the
    frame's border band) against the filter flow `sum_r K_r * (w_r x)` computed directly over
    the frame and its border band, on every frame pixel, for kernels that differ per region and
    a latent grid whose FFT padding holds values too (they blur into no frame pixel); and its
    adjoint against the inner product."""
    import jax.numpy as jnp
    from scipy.signal import fftconvolve

    from jaxdeblur._deconv import _fft
    from jaxdeblur._deconv._field import FieldBlur, field_geometry

    rng = np.random.default_rng(5)
    h, w, grid, k = 40, 50, (4, 3), 7
    kernels = rng.uniform(size=(grid[1], grid[0], k, k)).astype(np.float32)
    kernels /= kernels.sum(axis=(2, 3), keepdims=True)
    field = KernelField(kernels, region_centres((w, h), grid), (w, h), model="true")
    geom, patch, rows, cols, weights, pad = field_geometry((h, w), field, k)
    otfs = jnp.stack([_fft.psf_to_otf(jnp.asarray(q), patch) for q in kernels.reshape(-1, k, k)])
    op = FieldBlur(otfs, jnp.asarray(weights), jnp.asarray(rows), jnp.asarray(cols), pad, None)
    c = geom.offset
    latent = rng.uniform(size=geom.latent)  # the frame at offset c, its band, the FFT padding
    band = latent[:h + 2 * c, :w + 2 * c]
    wy = hat_weights(np.arange(-c, h + c), field.centres[:, 0, 1])
    wx = hat_weights(np.arange(-c, w + c), field.centres[0, :, 0])
    want = sum(fftconvolve(band * wy[j][:, None] * wx[i][None, :], kernels[j, i], "same")
               for j in range(grid[1]) for i in range(grid[0]))[c:c + h, c:c + w]
    got = np.asarray(op.blur(jnp.asarray(latent, jnp.float32)))[c:c + h, c:c + w]
    np.testing.assert_allclose(got, want, atol=1e-6)  # measured 1.5e-7
    a, b = (jnp.asarray(rng.standard_normal(geom.latent), jnp.float32) for _ in range(2))
    back = jnp.fft.irfft2(op.adjoint_spectrum(b), s=geom.latent)
    lhs, rhs = float(jnp.vdot(op.blur(a), b)), float(jnp.vdot(a, back))
    assert abs(lhs - rhs) <= 1e-5 * abs(lhs), (lhs, rhs)  # measured 8e-8 relative


def test_simulated_rotation_obeys_its_kernel_field(roll_scene):
    """The exact model (a sum of rotated sharp frames) against the field's filter flow with the
    true kernels on a fine grid, and against the centre kernel alone: the field explains the
    blurred frame several times better, and the blur is larger at the corners."""
    sim = roll_scene
    b = 8
    field = true_field(sim, (8, 6))
    eff = blur_field(sim.sharp.astype(np.float64), field)[b:-b, b:-b]
    centre = convolve2d(sim.sharp, sim.kernel_at((47.5, 35.5)), "same")[b:-b, b:-b]
    blurred = sim.blurred[b:-b, b:-b]
    err_field, err_centre = np.abs(eff - blurred).mean(), np.abs(centre - blurred).mean()
    assert err_field < 0.4 * err_centre, (err_field, err_centre)
    corner, middle = sim.displacement((0.0, 0.0)), sim.displacement((47.5, 35.5))
    assert np.ptp(corner, axis=0).max() > 3 * np.ptp(middle, axis=0).max()


def test_field_deconvolution_beats_one_kernel_and_matches_uniform(roll_scene):
    """Cho under the filter-flow blur with the true field restores the turning camera's frame
    better than Cho with the true centre kernel; and a field of one kernel repeated gives what
    `deconvolve` gives with it."""
    sim = roll_scene
    field = true_field(sim, (8, 6))
    ours = deconvolve_field(sim.blurred, field)
    one = np.asarray(jd.deconvolve(sim.blurred, sim.kernel_at((47.5, 35.5))))
    assert jd.psnr(ours, sim.sharp) > jd.psnr(one, sim.sharp) + 1.0
    k = field.kernels[2, 3]
    uniform = KernelField(np.broadcast_to(k, field.kernels.shape).copy(), field.centres, SIZE)
    a = deconvolve_field(sim.blurred, uniform)
    ref = np.asarray(jd.deconvolve(sim.blurred, k))
    assert np.abs(a - ref).max() < 1e-3


# A cheap rotation estimator (no consistency pass, no full-resolution refinement: fewer solves
# and one solver instance fewer to compile), shared by the API and the command-line test below.
ROTATION_CONFIG = dict(n_windows=4, consistency=False, refine_steps=0)


def test_rotation_estimate_gives_a_field_that_follows_the_roll(roll_scene):
    """A motion model beyond translation through the extension point: `estimate_kernel` with
    `Rotation` (vmapped per-window solves, as translation); the field's kernels match the true
    ones at every region, and `to_report` describes it."""
    sim = roll_scene
    cfg = jd.KernelConfig(**ROTATION_CONFIG, motion_model=Rotation(*sim.intrinsics))
    est = jd.estimate_kernel(sim.events, sim.t_begin, sim.t_end, config=cfg)
    assert est.motion and est.field is not None
    truth = true_field(sim, est.field.grid)
    r = est.field.grid[0] * est.field.grid[1]
    nccs = [jd.kernel_ncc(a, b) for a, b in zip(est.field.kernels.reshape(r, *est.field.kernels.shape[2:]),
                                                truth.kernels.reshape(r, *truth.kernels.shape[2:]))]
    assert min(nccs) > 0.8, nccs
    assert est.field.spread() > 1.0
    rep = est.to_report()["kernel_field"]
    assert rep["model"] == "rotation" and rep["grid"] == list(est.field.grid)


def test_joint_route_fits_one_rotation_spline_and_rasterises_its_flow(roll_scene, monkeypatch):
    """`trajectory="joint"` with a rotation: one spline of the three parameters fitted to all
    the events, started from the parameters that best explain the regions' paper-route paths
    (`parameter_trajectory`, exact on a field that is a rotation's flow). A fit that gains less
    than `JOINT_MIN_GAIN` is refused and the field is the paper route's; a kept one gives every
    region the kernel of the spline's own flow at its centre (refined regions included). The
    per-window solve is one compiled program for both routes (`core_config`)."""
    sim = roll_scene
    model = Rotation(*sim.intrinsics)
    points = region_centres(SIZE, (4, 3)).reshape(-1, 2)
    jac = flow_jacobians(model, points)
    theta = np.random.default_rng(0).normal(size=(7, 3))
    np.testing.assert_allclose(parameter_trajectory(np.einsum("rip,mp->rmi", jac, theta), jac), theta,
                               atol=1e-9)

    paper = jd.KernelConfig(**ROTATION_CONFIG, motion_model=model)
    joint = jd.KernelConfig(**ROTATION_CONFIG, trajectory="joint", motion_model=model)
    before = _solve.num_traces()
    est_paper = jd.estimate_kernel(sim.events, sim.t_begin, sim.t_end, config=paper)
    est = jd.estimate_kernel(sim.events, sim.t_begin, sim.t_end, config=joint)
    assert _solve.num_traces() - before <= 1
    fit = est.joint
    assert fit.control_points.shape == (fit.n_control, 3) and fit.contrast_fit >= fit.contrast_start
    gain = fit.contrast_fit / fit.contrast_start - 1
    assert fit.kept == (gain > _joint.JOINT_MIN_GAIN)
    if not fit.kept:  # (measured on this constant roll: a gain of 0.98 %, refused)
        np.testing.assert_array_equal(est.field.kernels, est_paper.field.kernels)

    # Every fit kept: the kernels are the fitted spline's.
    monkeypatch.setattr(_joint, "JOINT_MIN_GAIN", -1.0)
    est = jd.estimate_kernel(sim.events, sim.t_begin, sim.t_end, config=joint)
    fit, field = est.joint, est.field
    assert fit.kept
    paths = np.einsum("rip,mp->rmi", flow_jacobians(model, field.centres.reshape(-1, 2)),
                      fit.positions(est.trajectory.times))
    np.testing.assert_allclose(field.paths.reshape(paths.shape), paths, atol=1e-6)
    assert est.to_report()["joint"]["n_control"] == fit.n_control


def test_command_line_rotation_writes_the_field_that_deconvolve_takes(roll_scene, tmp_path, monkeypatch):
    """`deblur --motion rotation --field-out` restores as the API does and reports the field;
    `deconvolve --kernel F.npz` with that field gives the same frame. (The command line's
    estimator settings are the cheap ones above, so no program is compiled twice.)"""
    import json

    from jaxdeblur import cli

    sim = roll_scene
    monkeypatch.setattr(cli, "_kernel_config", lambda args: jd.KernelConfig(**ROTATION_CONFIG))
    jd.write_events(tmp_path / "ev.npz", sim.events)
    np.save(tmp_path / "blurred.npy", sim.blurred)
    intr = [str(v) for v in sim.intrinsics]
    code = cli.main(["deblur", "--events", str(tmp_path / "ev.npz"), "--frame", str(tmp_path / "blurred.npy"),
                     "--exposure", str(sim.t_begin), str(sim.t_end), "--out", str(tmp_path / "out.npy"),
                     "--motion", "rotation", "--intrinsics", *intr,
                     "--field-out", str(tmp_path / "field.npz"), "--report", str(tmp_path / "r.json")])
    assert code == 0
    config = jd.DeblurConfig(kernel=jd.KernelConfig(**ROTATION_CONFIG), motion="rotation",
                             intrinsics=sim.intrinsics)
    api = jd.deblur(sim.events, sim.blurred, sim.t_begin, sim.t_end, config=config)
    np.testing.assert_array_equal(np.load(tmp_path / "out.npy"), api.image)
    assert jd.psnr(api.image, sim.sharp) > jd.psnr(sim.blurred, sim.sharp) + 1.0
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["parameters"]["motion_model"] == "rotation"
    assert report["kernel"]["kernel_field"]["grid"] == list(api.kernel_estimate.field.grid)
    field = KernelField.load(tmp_path / "field.npz")
    np.testing.assert_array_equal(field.kernels, api.kernel_estimate.field.kernels)
    code = cli.main(["deconvolve", "--frame", str(tmp_path / "blurred.npy"), "--kernel", str(tmp_path / "field.npz"),
                     "--out", str(tmp_path / "again.npy")])
    assert code == 0
    np.testing.assert_array_equal(np.load(tmp_path / "again.npy"), api.image)
    # The same intrinsics from a DV calibration file (dv-processing's JSON, float32 values).
    write_dv_calibration(tmp_path / "calibration.json", sim.intrinsics, SIZE)
    code = cli.main(["deblur", "--events", str(tmp_path / "ev.npz"), "--frame", str(tmp_path / "blurred.npy"),
                     "--exposure", str(sim.t_begin), str(sim.t_end), "--out", str(tmp_path / "cal.npy"),
                     "--motion", "rotation", "--calibration", str(tmp_path / "calibration.json"),
                     "--report", str(tmp_path / "cal.json")])
    assert code == 0
    report = json.loads((tmp_path / "cal.json").read_text())["parameters"]
    assert report["calibration"]["camera"] == "DAVIS346_0"
    # This scene's intrinsics (70, 70, 47.5, 35.5) are exact in the file's float32: the same frame.
    assert report["intrinsics_px"] == list(sim.intrinsics)
    np.testing.assert_array_equal(np.load(tmp_path / "cal.npy"), api.image)


def test_dv_calibration_file_gives_the_intrinsics_and_rejects_bad_files(tmp_path):
    one = tmp_path / "one.json"
    write_dv_calibration(one, (250.5, 251.25, 172.5, 130.0), (346, 260))
    cal = jd.read_calibration(one)
    assert tuple(cal) == (250.5, 251.25, 172.5, 130.0)  # all exact in float32
    assert cal.resolution == (346, 260) and cal.camera == "DAVIS346_0"
    rig = tmp_path / "rig.json"
    write_dv_calibration(rig, (250.5, 251.25, 172.5, 130.0), (346, 260), cameras=("left", "right"), master=1)
    assert jd.read_calibration(rig).camera == "right"  # the master
    assert tuple(jd.read_calibration(rig, camera="left")) == (250.5, 251.25, 172.5, 130.0)
    with pytest.raises(InputError, match="no camera named 'middle'"):
        jd.read_calibration(rig, camera="middle")
    junk = tmp_path / "junk.xml"
    junk.write_text("<opencv_storage><x>1</x></opencv_storage>")
    with pytest.raises(InputError, match="junk.xml: not a DV calibration file"):
        jd.read_calibration(junk)
    with pytest.raises(InputError, match="missing.json: no such calibration file"):
        jd.read_calibration(tmp_path / "missing.json")
    # The rotation model checks the sensor the calibration was made for.
    with pytest.raises(InputError, match="one.json: camera 'DAVIS346_0' is calibrated for a 346x260 sensor"):
        motion_model("rotation", (640, 480), cal)
    assert motion_model("rotation", (346, 260), cal) == Rotation(250.5, 251.25, 172.5, 130.0)


def test_kernel_field_round_trips_and_rejects_bad_files(tmp_path):
    field = KernelField(np.full((2, 3, 3, 3), 1 / 9, np.float32), region_centres((30, 20), (3, 2)), (30, 20))
    path = tmp_path / "f.npz"
    field.save(path)
    back = KernelField.load(path)
    np.testing.assert_array_equal(back.kernels, field.kernels)
    assert back.sensor_size == (30, 20) and back.grid == (3, 2)
    bad = tmp_path / "bad.npz"
    np.savez(bad, kernels=np.ones((2, 2)))
    with pytest.raises(InputError, match="bad.npz"):
        KernelField.load(bad)
    with pytest.raises(InputError, match="odd"):
        KernelField(np.ones((2, 3, 4, 4)), region_centres((30, 20), (3, 2)), (30, 20))
    with pytest.raises(InputError, match="30x20 frame"):
        deconvolve_field(np.zeros((21, 30)), field)


def test_motion_names_and_intrinsics():
    from jaxdeblur import cli

    assert cli.MOTIONS == MOTIONS
    with pytest.warns(UserWarning, match="field of view"):
        model = motion_model("rotation", (346, 260))
    assert model == Rotation(*default_intrinsics((346, 260)))
    assert motion_model("affine", (346, 260), (1.0, 1.0, 10.0, 20.0)) == Affine(10.0, 20.0)
    for bad in ((1.0, 2.0, 3.0), (0.0, 1.0, 2.0, 3.0), ("a", 1, 2, 3), (np.nan, 1, 2, 3)):
        with pytest.raises(InputError, match="intrinsics"):
            check_intrinsics(bad)
    with pytest.raises(InputError, match="motion"):
        jd.DeblurConfig(motion="spin")
    with pytest.raises(ValueError, match="motion_model"):
        jd.KernelConfig(motion_model="translation")
