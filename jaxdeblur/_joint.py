"""Joint trajectory refinement: one cubic B-spline of the content displacement over the whole
exposure, fitted to all of the exposure's events at once (`KernelConfig(trajectory="joint")`).

The per-window route (`_solve`, `_refit`, `_trajectory`: per-window velocities, quadratic fit,
eq. 5) constrains each window's displacement with that window's events only; their errors add
up along the exposure, and a velocity that reverses inside a window is not representable. The
joint route keeps that route as the start and then maximises the contrast of ONE image of all
the exposure's events, each moved to mid-exposure along one continuous trajectory:

    d(t) = sum_k B_k(s) c_k - sum_k B_k(1/2) c_k,    s = (t - t_begin) / (t_end - t_begin),

`B_k` the uniform cubic B-spline basis of `K` control points `c_k` `[K, 2]` px (knots every
`(t_end - t_begin) / (K - 3)` s over the exposure, three more beyond each end), so `d(t_mid) =
0` holds by construction (the common offset of the control points is not observable and the
solver never moves along it). The objective is the windows' family: the variance of the
smoothed IWE with the field-of-view taper and seeded sub-pixel jitter, on a count image (on a
path that reverses, an edge fires with both polarities, which cancel in a polarity image once
the warp brings them together: a polarity image's maximum leaves the truth by about 2 px). BFGS
(optimistix) over all control points at once, in coordinates where every step moves the events
by its length in px rms (`control_preconditioner`: the spline's control points overlap and those
near the exposure's ends move few events, so their curvatures spread over three to four orders
of magnitude), with a coarse-to-fine smoothing schedule (`JOINT_SIGMAS`), as the inter-frame
span refinement does (`scaled_bfgs` is shared with it).
The start is the least-squares fit of the spline to the per-window route's dense trajectory
(`fit_spline`).

Event times: an event marks the END of a threshold step of its pixel's log intensity, so one
image of the whole exposure warped at the raw times is biased: each event lags the edge that
fired it by about half its pixel's inter-event interval, along the motion, a constant offset
inside a short window but one that points opposite ways on the two sides of a turn, and the
image is then sharpest on a path off the truth. The fit therefore warps each event at the middle
of its step (`step_centre_times`). What bias remains (the pixel's bandwidth, weakly textured
directions) still lets the fit wander from a start that was already right, so it is kept only
where its contrast at the finest smoothing beats the start's by more than `JOINT_MIN_GAIN`
(relative), as where the windows could not follow the motion (docs/algorithms.md, section 4),
and where it also beats the start on the same events read as a band-limited pixel's
(`lag_check_events`): a lagging pixel's events make a whole-exposure image sharpest on a path
off the truth, which that reading of their times does not reward.
The kernel is `rasterise_kernel` of the kept spline sampled densely over the
exposure (`spline_positions`), nothing in between.

`K` follows what the events support (`choose_control_points`, docs/algorithms.md): one control
point per 45 degrees of turning of the per-window velocities (a reversal is 180 degrees) on top
of the four of a single cubic, at most one per `EVENTS_PER_CONTROL` events, within
`[K_MIN, K_MAX]`.

Pure JAX for the loss and the solve (`refine_spline`, compiled as `refine_spline_jit`; it
`vmap`s over frames padded to one length); host-side numpy for the event subset, the start
fit and the acceptance (`joint_refinement`).
"""

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from . import _contrast
from ._compile import jit
from ._custom_types import Array, Float
from ._events import Events, pixel_order
from ._kernel import rasterise_kernel
from ._lag import exposure_run_starts
from ._motion import LinearFlow
from ._windows import bucket_length

#: Most events of the exposure the joint fit uses: a seeded, evenly spread subset (one event
#: drawn at random from each of `JOINT_EVENTS` equal runs of the time-ordered events).
JOINT_EVENTS = 65536
#: Smoothing of the joint fit's IWE, px, coarse to fine (a wide first stage widens the basin,
#: the narrow last one lowers the smoothing's bias).
JOINT_SIGMAS = (2.0, 1.0, 0.5)
#: Sensor px per canvas px of the first (widest) stage; the others run at full resolution.
JOINT_COARSE_SCALE = 2
#: Smallest relative contrast gain of the fit over its start for the fit to be kept (above the
#: whole-exposure image's bias, see the module docstring).
JOINT_MIN_GAIN = 0.03
#: BFGS step budget per smoothing stage.
JOINT_STEPS = 64
#: BFGS tolerances of each stage (`atol` in px of event motion, the preconditioned
#: coordinates' unit).
JOINT_RTOL, JOINT_ATOL = 1e-5, 3e-3
#: Smoothing kernel half-width, canvas px (2 sigma at the first stage, on its coarse canvas,
#: and at the second).
JOINT_RADIUS = 2
#: Control-point rule (`choose_control_points`): bounds, turning per extra control point
#: (degrees) and events per control point.
K_MIN, K_MAX = 5, 16
TURN_PER_CONTROL_DEG = 45.0
EVENTS_PER_CONTROL = 4000
#: Longest interval, as a share of the exposure, between two events of one pixel and polarity
#: that still belong to one run of level steps (`step_centre_times`).
STEP_GAP = 0.05
#: Fewest samples of the spline handed to `rasterise_kernel` (equal time steps).
DENSE_SAMPLES = 2049


class JointEvents(eqx.Module):
    """The exposure's events for the joint fit, padded to a bucket length `L` (arrays only, so
    frames of one length stack and `vmap`).

    Attributes:
        x, y: `[L]` jittered positions, px (float32).
        s: `[L]` normalised time `(t - t_begin) / (t_end - t_begin)` in `[0, 1]`.
        w: `[L]` vote, 1 for an event (a count image), 0 for padding.
        available: `[]` int, events inside the exposure before the cap.
    """

    x: Float[Array, " L"]
    y: Float[Array, " L"]
    s: Float[Array, " L"]
    w: Float[Array, " L"]
    available: Array

    @property
    def used(self) -> int:
        """Events in the fit (host int)."""
        return int(np.sum(np.asarray(self.w) > 0))


def step_centre_times(x, y, t, p, sensor_width: int, gap: float) -> np.ndarray:
    """`[n]` event times moved back to the middle of the level step each event closes, s.

    An event fires when its pixel's log intensity has changed by the threshold since the
    pixel's previous event, so it marks the END of a step of change that took place over the
    interval since that previous event: warped as if it were the whole step, it lags the edge
    that fired it by half an interval, along the motion (docs/algorithms.md). The step's middle
    is `t - dt/2`, `dt` the interval to the pixel's previous event of the same polarity; for
    the first event of a run (no such event within `gap` s: the intensity has just turned, or
    the pixel was quiet) the next interval of the run stands in for it, and an isolated event
    keeps its time. `x, y, t, p` `[n]` in any order; returns times in the same order."""
    order, ks, ts = pixel_order(x, y, t, p, sensor_width)
    same = ks[1:] == ks[:-1]
    dt = np.diff(ts)
    before = np.r_[np.inf, np.where(same, dt, np.inf)]
    after = np.r_[np.where(same, dt, np.inf), np.inf]
    lag = np.where(before <= gap, before, np.where(after <= gap, after, 0.0)) / 2
    out = np.empty_like(ts)
    out[order] = ts - lag
    return out


def joint_events(events: Events, t_begin: float, t_end: float, *, seed: int,
                 cap: int = JOINT_EVENTS, image: str = "count", step_gap: float = STEP_GAP) -> JointEvents:
    """The events of `[t_begin, t_end]` (s) at their step-centre times (`step_centre_times`,
    gap `step_gap` of the exposure; 0 keeps the raw times): all when at most `cap`, else one
    drawn at random (seeded) from each of `cap` equal runs of them in time order; jittered by a
    seeded uniform +-0.5 px (integer coordinates make the contrast a staircase in sub-pixel
    motion); padded to `bucket_length`."""
    gap = step_gap * (t_end - t_begin)
    # The pixels' previous events up to `gap` before the exposure count as neighbours.
    j0, i0, i1 = np.searchsorted(events.t, [t_begin - gap, t_begin, t_end])
    if gap > 0:
        t_step = step_centre_times(events.x[j0:i1], events.y[j0:i1], events.t[j0:i1],
                                   events.p[j0:i1], events.sensor_size[0], gap)[i0 - j0:]
    else:  # no step is longer than 0 s: the raw times, without the pixel sort
        t_step = events.t[i0:i1]
    n = int(i1 - i0)
    rng = np.random.default_rng(seed)
    if n > cap:
        idx = np.floor((np.arange(cap) + rng.uniform(0.0, 1.0, cap)) * (n / cap)).astype(np.int64)
        idx = np.minimum(idx, n - 1)
    else:
        idx = np.arange(n)
    k = idx.size
    L = bucket_length(k)
    x, y, s, w = (np.zeros(L, np.float32) for _ in range(4))
    x[:k] = events.x[i0 + idx] + rng.uniform(-0.5, 0.5, k)
    y[:k] = events.y[i0 + idx] + rng.uniform(-0.5, 0.5, k)
    s[:k] = (t_step[idx] - t_begin) / (t_end - t_begin)
    s[k:] = 0.5
    w[:k] = 1.0 if image == "count" else events.p[i0 + idx]
    return JointEvents(x, y, s, w, available=np.asarray(n, np.int32))


# --------------------------------------------------------------------------------------------
# The spline.


def spline_basis(s, n_control: int):
    """`[..., K]` uniform cubic B-spline basis at normalised times `s` (`[...]`, `[0, 1]` is
    the exposure; `K - 3` segments). numpy in, numpy out (float64); jax in, jax out."""
    xp = np if isinstance(s, (np.ndarray, float, int)) else jnp
    s = xp.asarray(s)
    m = n_control - 3
    u = s * m
    j = xp.clip(xp.floor(u), 0, m - 1)
    f = u - j
    b = [(1 - f) ** 3 / 6, (3 * f**3 - 6 * f**2 + 4) / 6, (-3 * f**3 + 3 * f**2 + 3 * f + 1) / 6,
         f**3 / 6]
    k = xp.arange(n_control).astype(j.dtype)  # compared with the float segment index
    ji = j[..., None]
    out = sum(xp.where(k == ji + i, b[i][..., None], 0.0) for i in range(4))
    return out


def spline_positions(control, s):
    """`[..., 2]` displacement px at normalised times `s` of the spline with `control` `[K, 2]`
    px, 0 at `s = 1/2` (mid-exposure)."""
    k = control.shape[0]
    mid = spline_basis(0.5 if isinstance(control, np.ndarray) else jnp.float32(0.5), k)
    return spline_basis(s, k) @ control - mid @ control


def knot_times(n_control: int, t_begin: float, t_end: float) -> np.ndarray:
    """`[K + 4]` knot times s of the uniform spline (`K - 2` inside `[t_begin, t_end]`)."""
    m = n_control - 3
    return t_begin + (t_end - t_begin) * np.arange(-3, m + 4) / m


def fit_spline(times: np.ndarray, displacements: np.ndarray, n_control: int, t_begin: float,
               t_end: float) -> np.ndarray:
    """`[K, 2]` control points px of the least-squares spline through a dense curve (`times`
    `[M]` s, `displacements` `[M, 2]` px), offset so that the spline is 0 at mid-exposure."""
    s = (np.asarray(times, np.float64) - t_begin) / (t_end - t_begin)
    B = spline_basis(s, n_control)
    c, *_ = np.linalg.lstsq(B, np.asarray(displacements, np.float64), rcond=None)
    return c - spline_basis(0.5, n_control) @ c


def turning_deg(velocities: np.ndarray) -> float:
    """Total turn of a sequence of `[N, 2]` velocities, degrees (sum of the angles between
    consecutive ones; a reversal is 180)."""
    v = np.asarray(velocities, np.float64)
    if len(v) < 2:
        return 0.0
    a, b = v[:-1], v[1:]
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    ok = (na > 0) & (nb > 0)
    cos = np.einsum("ij,ij->i", a, b)[ok] / (na[ok] * nb[ok])
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).sum())


def choose_control_points(velocities: np.ndarray, n_events: int) -> tuple[int, dict[str, Any]]:
    """`K` and the reason: `4 + ceil(turn / TURN_PER_CONTROL_DEG)` for the per-window
    velocities' total turn (a cubic holds a straight or gently bent path; each further 45
    degrees of turning, a reversal being 180, needs about one more control point), at most
    `n_events / EVENTS_PER_CONTROL` (fewer events fix fewer parameters), within
    `[K_MIN, K_MAX]`."""
    turn = turning_deg(velocities)
    by_turn = 4 + math.ceil(turn / TURN_PER_CONTROL_DEG - 1e-9)
    by_events = n_events // EVENTS_PER_CONTROL
    k = int(np.clip(min(by_turn, by_events), K_MIN, K_MAX))
    limit = "turning" if by_turn <= by_events else "events"
    if k in (K_MIN, K_MAX) and k != min(by_turn, by_events):
        limit = "bound"
    return k, {"turn_deg": turn, "by_turn": int(by_turn), "by_events": int(by_events),
               "events": int(n_events), "limited_by": limit}


# --------------------------------------------------------------------------------------------
# Loss and solve (pure JAX).


def spline_loss(control, ev: JointEvents, sigma, canvas: _contrast.Canvas, *, fov_taper: float,
                objective: str = "variance", model: LinearFlow | None = None):
    """Negative contrast (normalised by the event count) of the smoothed count IWE of `ev`
    moved to mid-exposure along the spline `control`, smoothing `sigma` px: `[K, 2]` px of the
    content's displacement (a translation), or, with a linear-flow `model`, `[K, P]` of its
    parameters (each event moved by the model's flow at its own position of the parameters'
    change from mid-exposure to its time)."""
    d = spline_positions(control, ev.s)
    if model is None:
        xw, yw = ev.x - d[:, 0], ev.y - d[:, 1]
    else:
        dx, dy = model.flow(d.T, ev.x, ev.y)
        xw, yw = ev.x - dx, ev.y - dy
    return _contrast.warped_loss(
        xw, yw, ev.w, sigma, canvas, radius=JOINT_RADIUS, objective=objective, fov_taper=fov_taper,
    )


def scaled_bfgs(loss, u0, probe, *, max_steps: int, rtol: float, atol: float):
    """BFGS of `loss(u, None)` from `u0`, the loss divided by its curvature along `probe` (a
    1 px change that moves most events: the solver's unit initial Hessian is then about
    right). Returns `(u, steps)`; `u` is the start unless the solve is finite and lowers the
    loss. Pure JAX (jit, vmap)."""
    f0, fp, fm = loss(u0, None), loss(u0 + probe, None), loss(u0 - probe, None)
    curv = jnp.maximum(jnp.abs(fp + fm - 2.0 * f0), 1e-6 * jnp.abs(f0) + 1e-12)
    sol = optx.minimise(
        lambda v, a: loss(v, a) / curv, optx.BFGS(rtol=rtol, atol=atol), u0, max_steps=max_steps,
        throw=False,
    )
    ok = jnp.all(jnp.isfinite(sol.value)) & (loss(sol.value, None) <= f0)
    return jnp.where(ok, sol.value, u0), sol.stats["num_steps"]


def control_preconditioner(ev: JointEvents, n_control: int) -> Float[Array, "K K"]:
    """`P` `[K, K]` with `P P^T = G^-1` up to a scalar, `G = sum_i w_i b_i b_i^T` the Gram matrix
    of the events' spline weights `b_i = B(s_i) - B(1/2)` (the basis as the warp sees it).

    A control point moves the events of its four knot intervals only, by its basis weight, so
    near a solution the loss's Hessian in the control points is about `G` (one axis) times a
    per-event curvature: control points near the ends of the exposure move few events, and
    neighbours overlap. In `v` with `c = P v` that Hessian is about the identity, which is what
    BFGS's unit initial Hessian assumes. `P` is scaled so that every unit change of `v` moves
    the events by 1 px rms (`P^T G P = sum_i w_i I`), so the solver's `atol` is in px. The
    common offset of all control points moves no event (`G 1 = 0`); it is given the mean
    curvature, so `G` stays invertible without disturbing the rest. A ridge of `1e-5` of the
    mean curvature bounds `G`'s condition number for the float32 factorisation (an end control
    point moves about 1 % of a middle one's event weight; one with no events at all would
    make `G` singular)."""
    b = spline_basis(ev.s, n_control) - spline_basis(jnp.float32(0.5), n_control)
    g = (b * ev.w[:, None]).T @ b
    mean = jnp.maximum(jnp.trace(g) / n_control, 1e-12)
    g = g + mean * (jnp.ones((n_control, n_control)) / n_control + 1e-5 * jnp.eye(n_control))
    chol = jnp.linalg.cholesky(g)  # g = L L^T, so P = L^-T
    events = jnp.maximum(jnp.sum(ev.w), 1.0)
    return jax.scipy.linalg.solve_triangular(chol, jnp.eye(n_control), lower=True).T * jnp.sqrt(events)


def refine_spline(control0, ev: JointEvents, canvas: _contrast.Canvas, *, fov_taper: float,
                  objective: str = "variance", sigmas: tuple[float, ...] = JOINT_SIGMAS,
                  max_steps: int = JOINT_STEPS, model: LinearFlow | None = None):
    """The joint fit from `control0` `[K, 2]` px (or `[K, P]` of a linear-flow `model`'s
    parameters, `spline_loss`): one `scaled_bfgs` per smoothing of `sigmas`, in turn, over the
    control points' change `c - c_stage = P v` (`control_preconditioner`); with two or more
    smoothings the first runs on a canvas of `JOINT_COARSE_SCALE` sensor px per canvas px (a
    wide smoothing needs no finer grid), the others on `canvas`.

    Returns `(control, loss_start, loss_fit, steps)`: the fitted control points (offset to 0 at
    mid-exposure), the loss of the start and of the fit at the finest smoothing, and the
    summed solver steps. Pure: `jax.vmap` over frames (stacked `control0` and `ev`) works."""
    k = control0.shape[0]
    precond = control_preconditioner(ev, k)
    # Probe: along the first axis (after preconditioning every direction is alike).
    probe = jnp.zeros_like(control0).at[k // 2, 0].set(1.0)

    def stage(carry, sg, on):
        c, steps = carry

        def loss(v, _):
            return spline_loss(c + precond @ v, ev, sg, on, fov_taper=fov_taper,
                               objective=objective, model=model)

        v, n = scaled_bfgs(loss, jnp.zeros_like(c), probe, max_steps=max_steps, rtol=JOINT_RTOL,
                           atol=JOINT_ATOL)
        return (c + precond @ v, steps + n), None

    carry = (control0, jnp.zeros((), jnp.int32))
    fine = sigmas
    if len(sigmas) > 1:
        # The same warp margin (`make_canvas` pads 4 canvas px beyond it), at a coarser scale.
        coarse = _contrast.make_canvas(canvas.sensor_size, margin=(canvas.pad - 4) * canvas.scale,
                                       scale=JOINT_COARSE_SCALE * canvas.scale)
        carry, _ = stage(carry, jnp.float32(sigmas[0]), coarse)
        fine = sigmas[1:]
    # The full-resolution stages are one scan: one instance of their solve in the program.
    (c, steps), _ = jax.lax.scan(lambda cr, sg: stage(cr, sg, canvas), carry,
                                 jnp.asarray(fine, jnp.float32))
    last = jnp.float32(sigmas[-1])
    f0 = spline_loss(control0, ev, last, canvas, fov_taper=fov_taper, objective=objective, model=model)
    f1 = spline_loss(c, ev, last, canvas, fov_taper=fov_taper, objective=objective, model=model)
    c = c - spline_basis(jnp.float32(0.5), k) @ c
    return c, f0, f1, steps


refine_spline_jit = jit(refine_spline)


def _start_and_fit_losses(controls, ev: JointEvents, canvas: _contrast.Canvas, *, fov_taper: float,
                          objective: str, model: LinearFlow | None):
    """`[2]` `spline_loss` of two stacked control-point sets `[2, K, P]` at the finest smoothing."""
    return jax.vmap(lambda c: spline_loss(c, ev, jnp.float32(JOINT_SIGMAS[-1]), canvas, fov_taper=fov_taper,
                                          objective=objective, model=model))(controls)


start_and_fit_losses_jit = jit(_start_and_fit_losses)


# --------------------------------------------------------------------------------------------
# Host side.


@dataclasses.dataclass(frozen=True)
class JointFit:
    """The joint route's spline (host-side numpy).

    Attributes:
        control_points: `[K, 2]` px, the fit's when kept, else the start's (`[K, P]` of a
            linear-flow model's parameters, px, on a kernel field's joint route).
        knot_times: `[K + 4]` s (`knot_times`).
        start_control_points: `[K, 2]` px, the least-squares fit to the per-window route.
        contrast_start, contrast_fit: normalised contrast (minus the loss, finest smoothing) of
            the start and of the fit.
        kept: whether the fit beat the start by more than `JOINT_MIN_GAIN`, and on the
            lag-corrected events (`lag_check_gain > 0`) where that was checked (then its spline
            is the kernel's; else the start's, the per-window route's curve as a spline).
        lag_check_gain: relative contrast gain of the fit over the start on the exposure's
            events with every run at its first event's time (`lag_check_events`, finest
            smoothing); None where not checked (the fit failed the first test, or the events
            were lag-corrected already) or where the start has no contrast there.
        n_control: `K`; `reason`: the rule's inputs (`choose_control_points`).
        events_used: events in the fit (after `JOINT_EVENTS`); `steps`: BFGS steps, all stages.
        start_kernel: `[k, k]` the per-window route's kernel (`rasterise_kernel` of its dense
            trajectory), for comparison; None on a kernel field (a kernel per region).
    """

    control_points: np.ndarray
    knot_times: np.ndarray
    start_control_points: np.ndarray
    contrast_start: float
    contrast_fit: float
    kept: bool
    n_control: int
    reason: dict[str, Any]
    events_used: int
    steps: int
    start_kernel: np.ndarray | None
    lag_check_gain: float | None = None

    def positions(self, times: np.ndarray) -> np.ndarray:
        """`[M, 2]` displacement px at `times` s (0 at mid-exposure); `[M, P]` parameters on a
        kernel field's joint route."""
        t0, t1 = self.knot_times[3], self.knot_times[-4]
        return spline_positions(self.control_points, (np.asarray(times, np.float64) - t0) / (t1 - t0))

    def to_report(self) -> dict[str, Any]:
        return {
            "n_control": self.n_control,
            "control_reason": {k: (float(v) if isinstance(v, float) else v) for k, v in self.reason.items()},
            "control_points_px": self.control_points.tolist(),
            "start_control_points_px": self.start_control_points.tolist(),
            "knot_times_s": self.knot_times.tolist(),
            "contrast_start": self.contrast_start,
            "contrast_fit": self.contrast_fit,
            "kept": self.kept,
            "events_used": self.events_used,
            "steps": self.steps,
            "lag_check_gain": self.lag_check_gain,
        }


def lag_check_events(events: Events, t_begin: float, t_end: float, *, seed: int) -> JointEvents:
    """`joint_events` of the exposure `[t_begin, t_end]` (s) read as a band-limited pixel's:
    every run of a pixel's events at its first event's time (`_lag.exposure_run_starts`, raw times,
    no step centres). A lagging pixel fires a run late and spread out after the edge that
    caused it; a whole-exposure image of its raw times is then sharpest on a path off the
    truth, and on this reading of them it is not. On an ideal pixel's events the reading blurs
    every path, and a fit that follows the motion better mostly still wins on it; it can
    refuse a right fit (docs/calibration.md#the-lag-corrected-check-lag_check_events)."""
    return joint_events(exposure_run_starts(events, t_begin, t_end), t_begin, t_end, seed=seed, step_gap=0.0)


def joint_canvas(sensor_size: tuple[int, int], reach: float) -> _contrast.Canvas:
    """The fit's canvas: a border for `reach` px of warp plus slack and the smoothing, rounded
    up to a power of two times 8 px (few distinct compiles)."""
    r = float(reach) + 8.0 + JOINT_RADIUS
    margin = 8.0 * 2 ** math.ceil(math.log2(max(r, 8.0) / 8.0))
    return _contrast.make_canvas(tuple(sensor_size), margin=margin)


def joint_refinement(ev: JointEvents, times: np.ndarray, displacements: np.ndarray,
                     velocities: np.ndarray, t_begin: float, t_end: float,
                     sensor_size: tuple[int, int], *, fov_taper: float, objective: str,
                     model: LinearFlow | None = None, reach: float | None = None,
                     lag_check: Callable[[], JointEvents] | None = None,
                     ) -> tuple[JointFit, np.ndarray, np.ndarray]:
    """The joint route from the per-window route's dense trajectory (`times` `[M]` s absolute,
    `displacements` `[M, 2]` px; with a linear-flow `model`, `[M, P]` of its parameters) and
    velocities `[N, 2]` px/s (`[N, P]`; for `K`). `reach`: the largest displacement anywhere
    in the frame, px (default: the largest of `displacements`). `lag_check`: the exposure's
    `lag_check_events`, made only when asked for (a fit that passes the contrast gain must also
    beat its start on them); None skips that test. Returns `(fit, times, displacements)`: the
    fitted spline sampled densely over the exposure when kept, else the per-window route's
    curve unchanged."""
    k, reason = choose_control_points(velocities, int(ev.available))
    c0 = fit_spline(times, displacements, k, t_begin, t_end)
    if reach is None:
        reach = float(np.max(np.abs(displacements))) if len(displacements) else 0.0
    canvas = joint_canvas(sensor_size, reach)
    c, f0, f1, steps = refine_spline_jit(jnp.asarray(c0, jnp.float32), ev, canvas,
                                         fov_taper=float(fov_taper), objective=objective, model=model)
    c = np.asarray(c, np.float64)
    f0, f1 = float(f0), float(f1)

    kept = bool(np.all(np.isfinite(c)) and np.isfinite(f1) and f0 < 0
                and f1 < f0 * (1.0 + JOINT_MIN_GAIN))
    lag_gain = None
    if kept and lag_check is not None:
        g0, g1 = np.asarray(start_and_fit_losses_jit(
            jnp.asarray(np.stack([c0, c]), jnp.float32), lag_check(), canvas, fov_taper=float(fov_taper),
            objective=objective, model=model), np.float64)
        lag_gain = float(g1 / g0 - 1.0) if g0 < 0 else None
        kept = lag_gain is not None and lag_gain > 0.0
    fit = JointFit(
        control_points=c if kept else c0, knot_times=knot_times(k, t_begin, t_end),
        start_control_points=c0, contrast_start=-f0, contrast_fit=-f1, kept=kept, n_control=k,
        reason=reason, events_used=ev.used, steps=int(steps),
        start_kernel=rasterise_kernel(np.asarray(displacements, np.float64)) if model is None else None,
        lag_check_gain=lag_gain,
    )
    if not kept:
        # The per-window route's own curve and kernel.
        return fit, np.asarray(times, np.float64), np.asarray(displacements, np.float64)
    # Dense samples of the fitted spline over the exposure (rasterise_kernel cuts longer steps
    # into pieces of at most MAX_STEP px).
    times = np.linspace(t_begin, t_end, max(len(times), DENSE_SAMPLES))
    return fit, times, spline_positions(c, (times - t_begin) / (t_end - t_begin))
