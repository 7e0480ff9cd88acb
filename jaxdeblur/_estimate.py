"""Blur kernel estimation from events, one exposure: the estimation seam and its result.

Paper sections 3.1.1 to 3.1.3. The seam every caller goes through (`estimate_kernel`,
`_batch.estimate_kernels`, `sweep.estimate_sweep`, the recording loop):

1. `prepare_exposure(events, t_begin, t_end, config) -> Exposure`: host; validates the exposure
   and slices it into `N` windows of length `T = window_length * D` (overlapping when above 1),
   padded to a bucket length (`_windows.make_windows`);
2. `solve_windows(windows, config, key) -> WindowSolution`: the compiled per-window core
   (`_solve.estimate_windows`: contrast maximisation of every window, vmapped passes);
3. `finish_estimate(solution, exposure, config, timings) -> KernelEstimate`: host; the motion
   decision (is there measurable motion?), the curvature-weighted refit of the displacements
   (`_refit.curvature_weighted_fit`), velocities `u / T` corrected to the window centres
   (`point_velocities`), the quadratic fit and integration of eq. 5 (`_trajectory.py`), the
   dense position curve and the kernel (`_kernel.py`); a delta kernel when the windows show no
   measurable motion. With `KernelConfig(trajectory="joint")` that curve starts the joint
   refinement (`_joint.joint_refinement`: one cubic B-spline over the exposure fitted to all
   its events), and the kernel is the fitted spline's.

Data flows one way: `_config` (settings) -> `_motion` (warp) -> `_solve` (jitted core) ->
`_refit` (host refit) -> this module.
"""

import dataclasses
import functools
import time
import typing
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from ._config import INITS as INITS, IMAGES as IMAGES, SOLVERS as SOLVERS
from ._config import KernelConfig as KernelConfig
from ._config import core_config
from ._custom_types import Array
from ._errors import InputError
from ._events import Events
from ._field import KernelField, pad_kernels, refine_paths, region_centres
from ._joint import JointEvents, JointFit, joint_events, joint_refinement, lag_check_events
from ._kernel import rasterise_kernel
from ._lag import exposure_run_starts, lag_corrected
from ._motion import LinearFlow, frame_centre
from ._refit import curvature_weighted_fit as curvature_weighted_fit
from ._refit import turning_differences as turning_differences
from ._solve import OWN_RESULTS, RESULT_NAMES
from ._solve import WindowResult as WindowResult
from ._solve import WindowSolution as WindowSolution
from ._solve import estimate_windows as estimate_windows
from ._solve import estimate_windows_jit as estimate_windows_jit
from ._solve import neighbour_prediction as neighbour_prediction
from ._solve import result_names
from ._trajectory import dense_trajectory, interval_displacements, point_velocities, samples_for
from ._windows import WindowInfo, Windows, bucket_length, make_windows, pad_windows, padded_length


class Trajectory(typing.NamedTuple):
    """Dense displacement curve: `times` `[M]` s (absolute, float64) and `displacements`
    `[M, 2]` px of the content relative to mid-exposure."""

    times: np.ndarray
    displacements: np.ndarray


@dataclasses.dataclass(frozen=True)
class KernelEstimate:
    """Result of `estimate_kernel` for one exposure (host-side numpy arrays).

    Attributes:
        kernel: `[k, k]` float32 PSF (docs/contract.md conventions), a delta when `motion` is False.
        velocities: `[N, 2]` content velocity px/s at the window centres (zero when
            `motion` is False).
        window_velocities: `[N, 2]` px/s, each window's linear-warp estimate (displacement over
            the window / T) before the midpoint correction.
        window_times: `[N]` window centres `t_i`, s.
        window_length: `T`, s.
        trajectory: dense displacement curve over the exposure.
        displacements: `[N, 2]` px, eq. 5 displacement over each interval.
        result: `[N]` int codes (`WindowResult` order), `result_names` their names.
        objective: `[N]` objective at the solution (negative normalised contrast; NaN where
            the displacement was interpolated).
        improvement: `[N]` contrast gain of the grid optimum over zero motion.
        event_counts: `[N]` events in each window (before the cap); `events_used` after it.
        steps: `[N]` solver steps.
        curvature: `[N, 2, 2]` Hessian of each window's loss at its solution, per px^2
            (`WindowSolution.curvature`); its eigenvalue ratio says how much worse the events
            determine one direction of the motion than the other.
        turn_deg: `[2]` turn per window spacing of the refit's motion model, degrees, x and y
            (`curvature_weighted_fit`; 0 = polynomial motion).
        motion: False when the windows show no measurable motion (the kernel is then a
            delta); `motion_evidence` holds the two statistics it was decided on.
        timings: seconds per stage (`windows`, `solve` (includes any compile), `kernel`
            (includes the joint refinement and its compile)).
        joint: the joint route's spline (`_joint.JointFit`: control points, knot times, its
            contrast and the start's, `K` and why); None on the paper route or without motion.
        field: the kernel of each region (`_field.KernelField`) for a motion model whose blur
            varies over the frame (`Rotation`, `Affine`); None for `Translation`. `kernel` is
            then the frame centre's.
        pixel_lag: with `KernelConfig(pixel_lag="correct")`, `{"mode", "interval_growth"}`
            (`_lag.lag_corrected`: the exposure's runs' growing intervals as recorded, a hint of
            a lagging pixel); else None.
    """

    kernel: np.ndarray
    velocities: np.ndarray
    window_velocities: np.ndarray
    window_times: np.ndarray
    window_length: float
    trajectory: Trajectory
    displacements: np.ndarray
    result: np.ndarray
    result_names: tuple[str, ...]
    objective: np.ndarray
    improvement: np.ndarray
    event_counts: np.ndarray
    events_used: np.ndarray
    steps: np.ndarray
    curvature: np.ndarray
    turn_deg: np.ndarray
    motion: bool
    motion_evidence: dict[str, float]
    t_begin: float
    t_end: float
    timings: dict[str, float]
    joint: JointFit | None = None
    field: KernelField | None = None
    pixel_lag: dict[str, Any] | None = None

    @property
    def messages(self) -> tuple[str, ...]:
        """Human-readable meaning of each window's result code."""
        return tuple(WindowResult[getattr(WindowResult, n)] for n in self.result_names)

    def to_report(self) -> dict[str, Any]:
        """A JSON-able summary (lists and floats only); `joint` only on the joint route."""

        def fl(a):
            return [None if not np.isfinite(v) else float(v) for v in np.ravel(a)]

        out = {
            "t_begin": self.t_begin,
            "t_end": self.t_end,
            "n_windows": int(self.velocities.shape[0]),
            "window_length_s": float(self.window_length),
            "window_times_s": fl(self.window_times),
            "velocities_px_per_s": [fl(v) for v in self.velocities],
            "window_velocities_px_per_s": [fl(v) for v in self.window_velocities],
            "displacements_px": [fl(d) for d in self.displacements],
            "result": list(self.result_names),
            "result_messages": list(self.messages),
            "objective": fl(self.objective),
            "improvement": fl(self.improvement),
            "event_counts": [int(c) for c in self.event_counts],
            "events_used": [int(c) for c in self.events_used],
            "solver_steps": [int(c) for c in self.steps],
            "curvature_anisotropy": fl(curvature_anisotropy(self.curvature)),
            "turn_per_window_deg": fl(self.turn_deg),
            "motion": bool(self.motion),
            "motion_evidence": {k: (float(v) if np.isfinite(v) else None)
                                for k, v in self.motion_evidence.items()},
            "kernel_size": int(self.kernel.shape[0]),
            "kernel_centre_of_mass_px": fl(kernel_centre(self.kernel)),
            "timings_s": {k: float(v) for k, v in self.timings.items()},
        }
        if self.joint is not None:
            out["joint"] = self.joint.to_report()
        if self.pixel_lag is not None:
            growth = self.pixel_lag["interval_growth"]
            out["pixel_lag"] = dict(self.pixel_lag, interval_growth=float(growth) if np.isfinite(growth) else None)
        if self.field is not None:
            out["kernel_field"] = {
                "model": self.field.model,
                "grid": list(self.field.grid),
                "centres_px": [[fl(c) for c in row] for row in self.field.centres],
                "kernel_size": int(self.field.kernels.shape[-1]),
                "kernel_centre_of_mass_px": [[fl(kernel_centre(k)) for k in row]
                                             for row in self.field.kernels],
            }
        return out


def curvature_anisotropy(curvature: np.ndarray) -> np.ndarray:
    """`[N]` ratio of the largest to the smallest eigenvalue of each window's `[2, 2]`
    curvature (inf where the smallest is not positive: a direction the events do not fix;
    NaN where the curvature is not finite)."""
    c = np.asarray(curvature, np.float64)
    finite = np.all(np.isfinite(c), axis=(1, 2))
    ev = np.linalg.eigvalsh(np.where(finite[:, None, None], c, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(ev[:, 0] > 0, ev[:, 1] / ev[:, 0], np.inf)
    return np.where(finite, ratio, np.nan)


def kernel_centre(kernel: np.ndarray) -> np.ndarray:
    """Centre of mass `(dx, dy)` px of a kernel relative to its centre pixel."""
    k = np.asarray(kernel, np.float64)
    c = k.shape[0] // 2
    r, q = np.mgrid[: k.shape[0], : k.shape[1]]
    m = k.sum()
    return np.array([(k * q).sum() / m - c, (k * r).sum() / m - c])


class Exposure(typing.NamedTuple):
    """One validated exposure, ready for the jitted core (`prepare_exposure`).

    Attributes:
        windows: its padded windows (`[N, L]` arrays).
        info: host-side facts about them (centres, `T`, `D` in s, event counts).
        t_begin, t_end: the exposure, s (float64).
        timings: seconds of the preparation (`windows`).
        joint: the exposure's events for the joint refinement (`trajectory="joint"`), else
            None.
        pixel_lag: `_lag.lag_corrected`'s report (`KernelConfig.pixel_lag="correct"`), else None.
        lag_check: the exposure's events for the joint fit's second test
            (`_joint.lag_check_events`; `trajectory="joint"` on uncorrected events), else None.
    """

    windows: Windows
    info: WindowInfo
    t_begin: float
    t_end: float
    timings: dict[str, float]
    joint: JointEvents | None = None
    pixel_lag: dict[str, Any] | None = None
    lag_check: Callable[[], JointEvents] | None = None


def frame_key(config: KernelConfig) -> Array:
    """PRNG key of a frame's sub-pixel jitter (every frame uses the same: `config.seed`)."""
    return jr.PRNGKey(config.seed)


def prepare_exposure(events: Events, t_begin: float, t_end: float, config: KernelConfig) -> Exposure:
    """Validate the exposure `[t_begin, t_end]` (s) of `events` and build its padded windows.

    Raises:
        InputError: not an `Events` packet, `t_end <= t_begin` (or not finite), an empty
            packet, an exposure outside the events' time range, or no events inside it.
    """
    if not isinstance(events, Events):
        raise InputError(f"events must be an Events packet, got {type(events).__name__}")
    t_begin = float(t_begin)
    t_end = float(t_end)
    if not (np.isfinite(t_begin) and np.isfinite(t_end)) or t_end <= t_begin:
        raise InputError(f"exposure must have t_end > t_begin, got [{t_begin}, {t_end}] s")
    if len(events) == 0:
        raise InputError("the event set is empty")
    if t_end <= events.t[0] or t_begin > events.t[-1]:
        raise InputError(
            f"exposure [{t_begin}, {t_end}] s lies outside the events' time range "
            f"[{events.t[0]}, {events.t[-1]}] s"
        )
    t0 = time.perf_counter()
    lag = None
    if config.pixel_lag == "correct":
        events, lag = lag_corrected(events, t_begin, t_end)
    windows, info = make_windows(
        events, t_begin, t_end, n_windows=config.n_windows,
        window_length=float(config.window_length), max_events=config.max_events,
        seed=config.seed, round_down=config.round_down,
    )
    inside = np.searchsorted(events.t, [t_begin, t_end])
    if inside[1] - inside[0] == 0:
        raise InputError(f"no events inside the exposure [{t_begin}, {t_end}] s")
    joint = check = None
    if config.trajectory == "joint":
        joint = joint_events(events, t_begin, t_end, seed=config.seed)
        if lag is None:  # made only if a fit passes the first test
            check = functools.partial(lag_check_events, events, t_begin, t_end, seed=config.seed)
    return Exposure(windows, info, t_begin, t_end, {"windows": time.perf_counter() - t0}, joint, lag, check)


def padded_window_length(events: Events, t_begin: float, t_end: float, config: KernelConfig) -> int:
    """The window length `L` `prepare_exposure` pads this exposure to, from the window counts
    alone (nothing is gathered or validated; with `pixel_lag="correct"`, of the corrected
    events, whose windows it counts)."""
    if config.pixel_lag == "correct":
        events = exposure_run_starts(events, t_begin, t_end)
    return padded_length(events, t_begin, t_end, n_windows=config.n_windows,
                         window_length=float(config.window_length), max_events=config.max_events,
                         round_down=config.round_down)


def solve_windows(windows: Windows, config: KernelConfig, key: Array) -> WindowSolution:
    """The compiled per-window core (`estimate_windows_jit`) on one exposure's windows, waited
    for (device arrays)."""
    return jax.block_until_ready(estimate_windows_jit(windows, core_config(config), key))


class WindowPath(typing.NamedTuple):
    """The paper route's path of one point from its windows' displacements (`window_path`).

    Attributes:
        velocities: `[N, 2]` px/s at the window centres (zero without motion).
        window_velocities: `[N, 2]` px/s, the refitted displacements over `T`.
        cos_turn: `[2]` the refit's turn per window spacing (cosine), x and y.
        times: `[M]` s from the exposure's start; `displacements` `[M, 2]` px (mid-exposure 0).
    """

    velocities: np.ndarray
    window_velocities: np.ndarray
    cos_turn: np.ndarray
    times: np.ndarray
    displacements: np.ndarray


def window_path(
    u: np.ndarray, curvature: np.ndarray, own: np.ndarray, motion: bool, info: WindowInfo,
    config: KernelConfig, samples_per_interval: int | None = None,
) -> WindowPath:
    """Eq. 5 for one point: the curvature-weighted refit of its windows' displacements `u`
    `[N, 2]` px (curvatures `[N, 2, 2]`, `own` `[N]` the windows solved on their own), the
    velocities at the window centres and the dense displacement curve (zero without motion),
    sampled `samples_per_interval` times per window spacing (`None`: `samples_for`)."""
    u, cos_turn = curvature_weighted_fit(u, curvature, own, float(config.trajectory_stiffness))
    window_velocities = u / info.length
    v = window_velocities
    if config.midpoint_correction:
        v = point_velocities(v, float(info.length / info.spacing), taper=config.taper,
                             cos_turn=cos_turn)
    if not motion:
        v = np.zeros_like(v)
    S = samples_per_interval or samples_for(v, info.spacing)
    # numpy inputs: the trajectory functions run in numpy (float64, no dispatch cost).
    times, disp = dense_trajectory(v, float(info.spacing), samples_per_interval=S)
    return WindowPath(v, window_velocities, cos_turn, np.asarray(times, np.float64),
                      np.asarray(disp, np.float64))


def finish_estimate(
    solution: WindowSolution, exposure: Exposure, config: KernelConfig, timings: dict[str, float]
) -> KernelEstimate:
    """Host step after the solve: the motion decision, the refit, the trajectory and the kernel
    of one exposure (`solution` per window, host or device arrays). `timings` are reported with
    `kernel` (this step's seconds) added."""
    t2 = time.perf_counter()
    info = exposure.info
    u = np.asarray(solution.displacement, np.float64)
    names = result_names(solution.result)
    codes = np.array([RESULT_NAMES.index(nm) for nm in names], np.int32)
    improvement = np.asarray(solution.improvement, np.float64)
    own = np.array([nm in OWN_RESULTS for nm in names])
    # Motion needs evidence from the windows together: noise alone (a still camera, flicker)
    # lets windows fit warps that gain a little contrast, but they gain little and disagree
    # with each other. Either a clear median gain, or windows that agree (each close to what
    # its neighbours predict), counts as motion.
    gain = float(np.median(improvement[own])) if own.any() else 0.0
    inconsistency = float("inf")
    # The parameters (px, for every model; the displacement itself for a translation): a
    # camera that only rolls does not move the frame centre.
    params = np.asarray(solution.params, np.float64)
    if own.sum() >= 3 and len(u) >= 3:
        idx = np.arange(len(u))
        filled = np.stack([np.interp(idx, idx[own], params[own, k])
                           for k in range(params.shape[1])], axis=-1)
        pred = neighbour_prediction(filled)
        ratio = np.linalg.norm(filled - pred, axis=1) / np.maximum(
            np.linalg.norm(filled, axis=1), 1e-6
        )
        inconsistency = float(np.median(ratio[own]))
    motion = gain > float(config.min_improvement) or (
        gain > 0.0 and inconsistency < float(config.max_inconsistency)
    )
    curvature = np.asarray(solution.curvature, np.float64)
    path = window_path(u, curvature, own, motion, info, config)
    v, window_velocities, cos_turn = path.velocities, path.window_velocities, path.cos_turn
    times = exposure.t_begin + path.times
    disp = path.displacements
    joint = field = None
    if isinstance(config.motion_model, LinearFlow):
        field, joint, joint_times = kernel_field(solution, own, motion, exposure, config)
        if joint is not None and joint.kept:
            # The centre's path is the fitted one too (the report's trajectory and kernel).
            times = joint_times
            centre = frame_centre(exposure.windows.sensor_size)
            disp = joint.positions(times) @ np.asarray(config.motion_model.jacobian(centre), np.float64).T
    elif motion and exposure.joint is not None:
        joint, times, disp = joint_refinement(
            exposure.joint, times, disp, v, exposure.t_begin, exposure.t_end,
            exposure.windows.sensor_size, fov_taper=config.fov_taper, objective=config.objective,
            lag_check=exposure.lag_check,
        )
    kernel = rasterise_kernel(disp)
    d = interval_displacements(v, float(info.spacing))
    timings = dict(timings, kernel=time.perf_counter() - t2)
    return KernelEstimate(
        kernel=kernel,
        velocities=v,
        window_velocities=window_velocities,
        window_times=info.times,
        window_length=float(info.length),
        trajectory=Trajectory(times=times, displacements=disp),
        displacements=d,
        result=codes,
        result_names=names,
        objective=np.asarray(solution.loss, np.float64),
        improvement=improvement,
        event_counts=np.asarray(info.available),
        events_used=np.asarray(exposure.windows.count),
        steps=np.asarray(solution.steps),
        curvature=curvature,
        turn_deg=np.degrees(np.arccos(np.clip(cos_turn, -1.0, 1.0))),
        motion=motion,
        motion_evidence={"median_gain": gain, "inconsistency": inconsistency},
        t_begin=exposure.t_begin,
        t_end=exposure.t_end,
        timings=timings,
        joint=joint,
        field=field,
        pixel_lag=exposure.pixel_lag,
    )


#: A kernel field is refined until neighbouring regions' paths differ by at most this, px rms
#: (the filter flow blends neighbouring kernels linearly, which holds only for kernels about a
#: pixel apart: docs/algorithms.md#kernel-fields), or it would exceed `MAX_FIELD_REGIONS`.
MAX_NEIGHBOUR_SHIFT = 1.0
MAX_FIELD_REGIONS = 400


@functools.partial(jax.jit, static_argnums=0)
def point_motion(model, params, hessians, points):
    """`([R, N, 2], [R, N, 2, 2])`: each window's displacement px at each of `R` points and the
    loss's curvature in it (the model's own conversion of `params` `[N, P]`, `hessians`
    `[N, P, P]`)."""
    def at(point):
        return jax.vmap(lambda q, h: (model.displacement(q, point),
                                      model.displacement_curvature(q, h, point)))(params, hessians)

    return jax.vmap(at)(points)


def kernel_field(
    solution: WindowSolution, own: np.ndarray, motion: bool, exposure: Exposure, config: KernelConfig,
) -> tuple[KernelField, JointFit | None, np.ndarray]:
    """The kernel of every region: at the centres of `config.field_grid`, the windows'
    motion-model parameters turned into that point's displacements and curvatures, then its own
    refit and path (eq. 5, `window_path`). On the joint route (`trajectory="joint"`) those
    paths start one spline of the model's parameters fitted to all the exposure's events
    (`joint_field_paths`), whose flow then gives every region's path. The grid is then refined
    (`refine_paths`) and each region's kernel rasterised from its path, all padded to one size.
    Returns the field, the joint fit (None on the paper route) and the paths' `[M]` times, s."""
    model = config.motion_model
    info, sensor_size = exposure.info, exposure.windows.sensor_size
    grid = tuple(config.field_grid)
    centres = region_centres(sensor_size, grid)
    points = centres.reshape(-1, 2)
    u, curv = (np.asarray(a, np.float64) for a in point_motion(
        model, jnp.asarray(solution.params, jnp.float32),
        jnp.asarray(solution.param_curvature, jnp.float32), jnp.asarray(points, jnp.float32)))
    # One time grid for every region, sampled for the fastest one, so the paths stack.
    S = max(samples_for(u[r] / info.length, info.spacing) for r in range(len(u)))
    region_paths = [window_path(u[r], curv[r], own, motion, info, config, S) for r in range(len(u))]
    times = exposure.t_begin + region_paths[0].times
    paths = np.stack([p.displacements for p in region_paths])  # [R, M, 2]
    joint = None
    if motion and exposure.joint is not None:
        joint, times, paths = joint_field_paths(paths, points, times, solution, exposure, config)
    paths = paths.reshape(grid[1], grid[0], -1, 2)
    centres, paths = refine_paths(centres, paths, sensor_size, MAX_NEIGHBOUR_SHIFT, MAX_FIELD_REGIONS)
    if joint is not None and joint.kept:
        # The refinement interpolates paths between centres; the fitted spline's flow is known
        # everywhere, so every region gets its own exactly.
        paths = np.einsum("rip,mp->rmi", flow_jacobians(model, centres.reshape(-1, 2)),
                          joint.positions(times)).reshape(*centres.shape[:2], -1, 2)
    kernels = [rasterise_kernel(d) for d in paths.reshape(-1, *paths.shape[2:])]
    side = max(k.shape[0] for k in kernels)
    gy, gx = centres.shape[:2]
    field = KernelField(kernels=pad_kernels(kernels, side).reshape(gy, gx, side, side),
                        centres=centres, sensor_size=tuple(sensor_size), model=model.name,
                        paths=paths)
    return field, joint, times


def flow_jacobians(model: LinearFlow, points: np.ndarray) -> np.ndarray:
    """`[R, 2, P]` the model's flow Jacobian at each of `points` `[R, 2]` px (float64)."""
    return np.stack([np.asarray(model.jacobian(jnp.asarray(p, jnp.float32)), np.float64) for p in points])


def parameter_trajectory(paths: np.ndarray, jac: np.ndarray) -> np.ndarray:
    """`[M, P]` the parameters whose flow is closest (least squares over the regions) to the
    regions' `paths` `[R, M, 2]` px at each of the `M` times; `jac` `[R, 2, P]`."""
    a = jac.reshape(-1, jac.shape[-1])  # [2R, P]
    b = paths.transpose(0, 2, 1).reshape(-1, paths.shape[1])  # [2R, M]
    theta, *_ = np.linalg.lstsq(a, b, rcond=None)
    return theta.T


def joint_field_paths(
    paths: np.ndarray, points: np.ndarray, times: np.ndarray, solution: WindowSolution,
    exposure: Exposure, config: KernelConfig,
) -> tuple[JointFit, np.ndarray, np.ndarray]:
    """The joint route of a linear-flow model: the regions' paper-route `paths` `[R, M, 2]` px
    (at `points` `[R, 2]`, `times` `[M]` s) give the parameter trajectory that explains them
    best (least squares over the regions at each time, `[M, P]`); `joint_refinement` fits one
    spline of the parameters to all the exposure's events from it; when kept, each region's
    path is the flow of that spline at its centre. Returns `(fit, times, paths)`."""
    model = config.motion_model
    jac = flow_jacobians(model, points)
    rates = np.asarray(solution.params, np.float64) / exposure.info.length  # [N, P] px/s, for K
    fit, times, theta = joint_refinement(
        exposure.joint, times, parameter_trajectory(paths, jac), rates, exposure.t_begin, exposure.t_end,
        exposure.windows.sensor_size, fov_taper=config.fov_taper, objective=config.objective,
        model=model, reach=float(np.max(np.abs(paths))) if paths.size else 0.0, lag_check=exposure.lag_check,
    )
    if not fit.kept:
        return fit, times, paths
    return fit, times, np.einsum("rip,mp->rmi", jac, theta)


def estimate_kernel(
    events: Events, t_begin: float, t_end: float, *, config: KernelConfig = KernelConfig(),
    min_length: int | None = None,
) -> KernelEstimate:
    """Estimate the blur kernel of the exposure `[t_begin, t_end]` (s) from `events`.

    Arguments:
        events: the event packet (`t` in s). It may extend beyond the exposure.
        t_begin, t_end: exposure, s (float64 host times).
        config: estimator settings.
        min_length: pad every window to at least this many events (rounded up to a bucket
            length), as `estimate_kernels` does: frames of one recording padded to one length
            share one compiled program. Padding changes no result.

    Returns:
        A `KernelEstimate`. Windows with too few events are interpolated from their
        neighbours (see `result`); a still scene gives `motion=False` and a delta kernel.

    Raises:
        InputError: `t_end <= t_begin`, an exposure outside the events' time range, or no
            events inside the exposure.
    """
    return estimate_exposure(prepare_exposure(events, t_begin, t_end, config), config, min_length)


def estimate_exposure(exposure: Exposure, config: KernelConfig, min_length: int | None = None) -> KernelEstimate:
    """`estimate_kernel` of an exposure already prepared (`prepare_exposure`: its windows do not
    depend on `config.motion_model`, so models can share them)."""
    windows = exposure.windows
    if min_length:
        windows = pad_windows(windows, bucket_length(max(int(min_length), windows.length)))
    t1 = time.perf_counter()
    solution = solve_windows(windows, config, frame_key(config))
    timings = dict(exposure.timings, solve=time.perf_counter() - t1)
    return finish_estimate(solution, exposure, config, timings)
