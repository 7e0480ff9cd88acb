"""Inter-frame motion from events (paper section 3.3, the event prediction of fusion).

The content displacement between two times (e.g. two frames' mid-exposures) comes from
contrast maximisation over the events between them: the kernel estimator's vmapped per-window
solve over the span padded by one window on each side, integrated by eq. 5, then refined by
maximising the contrast of the whole span's events moved along the whole trajectory at once
(`interframe_motion`). Pure JAX for the refinement's loss and solve; host-side numpy around it.
Accuracy and the calibration of its constants: `docs/calibration.md`.
"""

import dataclasses
import math
import time
from typing import Any

import jax.numpy as jnp
import numpy as np

from . import _contrast
from ._compile import jit
from ._errors import InputError
from ._estimate import KernelConfig, estimate_kernel, neighbour_prediction
from ._events import Events
from ._joint import scaled_bfgs
from ._trajectory import interval_displacements, position_in_interval, quadratic_coefficients
from ._windows import bucket_length

#: Default window length of the inter-frame motion estimate, s: the kernel estimator's 8
#: windows on the simulator's default 40 ms exposure.
DEFAULT_WINDOW_DURATION = 5e-3

#: Events used by the span refinement: a seeded uniform subset of the padded span's events
#: (calibration: `docs/calibration.md`).
SPAN_EVENTS = 65536
#: Smoothing of the span refinement's IWE, px, coarse to fine: a wide first stage widens the
#: basin (the per-window start can be several px off at the span's end), the narrow last one
#: lowers the bias the smoothing leaves (calibration: `docs/calibration.md`).
SPAN_SIGMAS = (2.0, 0.8, 0.4)
#: BFGS step budget per smoothing stage of the span refinement.
SPAN_STEPS = 96
_SPAN_RADIUS = 4  # smoothing kernel half-width, px (2 sigma at the coarse stage)


@dataclasses.dataclass(frozen=True)
class InterframeMotion:
    """Content motion between two times from the events around them (host-side numpy).

    Attributes:
        shift: `(dx, dy)` px, displacement of the content from `t_a` to `t_b`: content at `x`
            at `t_a` is at `x + shift` at `t_b`.
        t_a, t_b: s.
        span: `(begin, end)` s, the padded span the trajectory was estimated over (one window
            beyond `min(t_a, t_b)` and `max(t_a, t_b)` where the events reach).
        velocities: `[N, 2]` px/s at the window centres of `span` (after the refinement).
        window_times: `[N]` s.
        displacements: `[N, 2]` px over each window's interval (eq. 5). `lo` and `hi`
            (`min`/`max` of `t_a`, `t_b`) are interval boundaries: the intervals between them
            sum to the shift from the earlier to the later time.
        initial_shift: `(dx, dy)` px, the shift of the per-window estimate before the span
            refinement (equal to `shift` when it did not run).
        refined: whether the span refinement ran and was kept.
        contrast_gain: relative contrast gain of the refinement at its finest smoothing (0
            when it did not run).
        result_names: `[N]` per-window solver outcome (`WindowResult` names).
        event_counts: `[N]` events per window before any cap.
        replaced: `[N]` bool, windows whose per-window estimate disagreed with its neighbours
            and was replaced by their prediction before the refinement.
        motion: the estimator's verdict; False (no window shows measurable motion) gives a
            zero shift.
        timings: s per stage (`windows`, `solve` (includes any compile), `kernel`, `refine`
            (includes any compile)).
    """

    shift: tuple[float, float]
    t_a: float
    t_b: float
    span: tuple[float, float]
    velocities: np.ndarray
    window_times: np.ndarray
    displacements: np.ndarray
    initial_shift: tuple[float, float]
    refined: bool
    contrast_gain: float
    result_names: tuple[str, ...]
    event_counts: np.ndarray
    replaced: np.ndarray
    motion: bool
    timings: dict[str, float]

    def to_report(self) -> dict[str, Any]:
        return {
            "shift_px": [float(v) for v in self.shift],
            "initial_shift_px": [float(v) for v in self.initial_shift],
            "refined": self.refined,
            "contrast_gain": float(self.contrast_gain),
            "motion": self.motion,
            "t_a_s": self.t_a,
            "t_b_s": self.t_b,
            "span_s": [float(v) for v in self.span],
            "n_windows": int(len(self.window_times)),
            "window_results": list(self.result_names),
            "replaced_windows": [int(i) for i in np.flatnonzero(self.replaced)],
            "event_counts": [int(c) for c in self.event_counts],
        }


def _span_positions(u, tau):
    """Position curve of eq. 5 at `tau` (`[M]`, interval units from the span start), px.

    `u`: `[N, 2]` velocity samples at the interval centres in px per interval (`v D`); the
    curve is the running integral of the per-interval quadratics (`_trajectory`), 0 at
    `tau = 0`. Pure JAX (differentiable in `u`)."""
    n = u.shape[0]
    a, b, c = quadratic_coefficients(u)
    d = a + c / 12.0
    start = jnp.concatenate([jnp.zeros((1, 2), u.dtype), jnp.cumsum(d, axis=0)[:-1]])
    k = jnp.clip(jnp.floor(tau), 0, n - 1).astype(jnp.int32)
    t = (tau - k.astype(tau.dtype) - 0.5)[:, None]
    return start[k] + position_in_interval(a[k], b[k], c[k], t, 1.0)


def _span_loss(u, x, y, tau, w, tau_ref, sigma, canvas: _contrast.Canvas):
    """Negative contrast (normalised by the event count) of ONE count image of the span's
    events, each moved back along the whole trajectory `u` (`[N, 2]` px per interval) to
    `tau_ref` (`[1]`, interval units), smoothed by `sigma` px."""
    p = _span_positions(u, tau) - _span_positions(u, tau_ref)
    taps = _contrast.gaussian_taps(sigma, _SPAN_RADIUS)
    q = _contrast.quadratic_contrast(
        x - p[:, 0] + canvas.pad, y - p[:, 1] + canvas.pad, w, taps, canvas.height,
        canvas.width, "variance",
    )
    return -q / jnp.maximum(jnp.sum(w * w), 1.0)


_span_loss_jit = jit(_span_loss)


@jit
def _refine_stage(u0, x, y, tau, w, tau_ref, sigma, canvas: _contrast.Canvas, max_steps: int):
    """One smoothing stage of the span refinement (BFGS over all velocity samples at once);
    `sigma` is an array, so every stage runs one compiled program. Returns `(u, steps)`; `u`
    is the start unless the solve is finite and lowers the loss."""

    def loss(u, _):
        return _span_loss(u, x, y, tau, w, tau_ref, sigma, canvas)

    # Scale by the curvature along a 1 px change of the first interval (it moves almost
    # every event by 1 px), so the solver's unit initial Hessian is about right.
    e = jnp.zeros_like(u0).at[0, 0].set(1.0)
    return scaled_bfgs(loss, u0, e, max_steps=max_steps, rtol=1e-5, atol=1e-3)


def _replace_outliers(u: np.ndarray, *, tolerance: float = 1.5, relative: float = 0.5):
    """Per-window displacements far from what their neighbours predict (the estimator's
    cubic `neighbour_prediction`), replaced one at a time, the furthest first, by that
    prediction (a wrong-basin window, e.g. a repetitive texture's period, would otherwise
    start the span refinement far off). Returns `(u, replaced)`."""
    u = np.array(u, np.float64)
    replaced = np.zeros(len(u), bool)
    for _ in range(len(u) // 3):
        pred = neighbour_prediction(u)
        score = np.linalg.norm(u - pred, axis=1) / (tolerance + relative * np.linalg.norm(pred, axis=1))
        i = int(np.argmax(score))
        if score[i] <= 1.0:
            break
        u[i], replaced[i] = pred[i], True
    return u, replaced


def interframe_motion(
    events: Events,
    t_a: float,
    t_b: float,
    *,
    config: KernelConfig | None = None,
    window_duration: float | None = None,
    refine: bool = True,
    seed: int = 0,
) -> InterframeMotion:
    """Content displacement from time `t_a` to `t_b` by contrast maximisation over the events.

    1. **Per-window estimate.** `estimate_kernel` over the span `[lo, hi]` (`min`/`max` of the
       two times) padded by one interval on each side where the events reach, with `M =
       ceil((hi - lo) / window_duration)` intervals of `D = (hi - lo) / M` between `lo` and
       `hi` (so `lo` and `hi` are interval boundaries, and neither end of the shift sits on a
       one-sided end fit of eq. 5): per-window solves, midpoint correction, eq. 5.
    2. **Outliers.** Windows far from their neighbours' cubic prediction are replaced by it
       (`_replace_outliers`).
    3. **Span refinement** (not in the paper): per-window solves constrain only each
       window's displacement, so their errors add up along the span. The refinement maximises
       the contrast of one count image of the span's events (a seeded subset of
       `SPAN_EVENTS`), every event moved back along the whole eq. 5 trajectory, over all
       velocity samples at once (BFGS, smoothing `SPAN_SIGMAS` coarse to fine): events from
       both ends of the span must land on the same edges, which pins the end-to-end
       displacement. A count image, not polarity: on a turning path the same edge fires with
       both polarities, which cancel in a polarity image.

    A span the estimator's motion test calls still gets a zero shift. The shift only centres
    the SIFT search in `fuse`, whose gate checks it against the images. Accuracy against the
    simulator's truth (`benchmarks/fusion.py --shifts`) and known failures:
    `docs/calibration.md`.

    Args:
        events: the packet, t in s; must cover `[lo, hi]` (ideally one window more on each
            side: from the earlier frame's exposure start to the later one's exposure end).
        t_a, t_b: s, e.g. the mid-exposure times of two frames.
        config: per-window settings (`KernelConfig`); its `n_windows` is replaced by the
            window count. Default `KernelConfig()`.
        window_duration: target window length, s (default `DEFAULT_WINDOW_DURATION`; for a
            recording, `exposure / config.n_windows` keeps the windows of the kernel estimate).
        refine: run the span refinement (False: the per-window estimate alone, for comparison).
        seed: seed of the refinement's event subset and sub-pixel jitter.

    Returns:
        An `InterframeMotion`.

    Raises:
        InputError: non-finite or equal times, a span outside the events, no events in it.
    """
    if not isinstance(events, Events):
        raise InputError(f"events must be an Events packet, got {type(events).__name__}")
    t_a, t_b = float(t_a), float(t_b)
    if not (np.isfinite(t_a) and np.isfinite(t_b)) or t_a == t_b:
        raise InputError(f"inter-frame motion needs two distinct finite times, got {t_a}, {t_b} s")
    config = KernelConfig() if config is None else config
    window_duration = DEFAULT_WINDOW_DURATION if window_duration is None else float(window_duration)
    if not window_duration > 0:
        raise InputError(f"window_duration must be > 0 s, got {window_duration}")
    lo, hi = min(t_a, t_b), max(t_a, t_b)
    if len(events) == 0:
        raise InputError("the event set is empty")
    if lo < events.t[0] or hi > events.t[-1]:
        raise InputError(
            f"inter-frame span [{lo}, {hi}] s is not inside the events' time range "
            f"[{events.t[0]}, {events.t[-1]}] s"
        )
    m = max(1, math.ceil((hi - lo) / window_duration - 1e-9))
    D = (hi - lo) / m
    # One more interval on each side where the events reach: the shift's ends then lie
    # between windows, not on the one-sided end fits, whose errors are the largest.
    before = int(events.t[0] <= lo - D)
    after = int(events.t[-1] >= hi + D)
    begin, end = lo - before * D, hi + after * D
    n = m + before + after
    # The kernel estimator over the span, as for an exposure: same windows, solves, velocity
    # fit and eq. 5 integration, so the two stay in step.
    est = estimate_kernel(events, begin, end, config=dataclasses.replace(config, n_windows=n, trajectory="paper"))
    timings = dict(est.timings)
    sign = 1.0 if t_b > t_a else -1.0
    u0 = np.asarray(est.velocities, np.float64) * D
    replaced = np.zeros(n, bool)
    if est.motion and n >= 5:
        u0, replaced = _replace_outliers(u0)

    initial = sign * interval_displacements(u0, 1.0)[before : before + m].sum(0)
    u, refined, gain = u0, False, 0.0
    t0 = time.perf_counter()
    if refine and est.motion:
        # Only where the estimator saw motion: started where it saw none, the refinement also
        # "finds" motion in the background noise of a still scene (`docs/calibration.md`).
        u, refined, gain = _refine(events, begin, end, D, u0, seed)
    timings["refine"] = time.perf_counter() - t0
    d = interval_displacements(u, 1.0)  # px per interval (u is in px per interval)
    total = sign * d[before : before + m].sum(0)
    return InterframeMotion(
        shift=(float(total[0]), float(total[1])),
        t_a=t_a,
        t_b=t_b,
        span=(begin, end),
        velocities=u / D,
        window_times=np.asarray(est.window_times),
        displacements=d,
        initial_shift=(float(initial[0]), float(initial[1])),
        refined=refined,
        contrast_gain=gain,
        result_names=tuple(est.result_names),
        event_counts=np.asarray(est.event_counts),
        replaced=replaced,
        motion=bool(est.motion),
        timings=timings,
    )


def _refine(events: Events, begin: float, end: float, D: float, u0: np.ndarray, seed: int):
    """Host side of the span refinement: event subset, canvas, jitted solve, acceptance.
    Returns `(u, kept, contrast gain)`."""
    i0, i1 = np.searchsorted(events.t, [begin, end])
    idx = np.arange(i0, i1)
    rng = np.random.default_rng(seed)
    if idx.size > SPAN_EVENTS:
        idx = np.sort(rng.choice(idx, size=SPAN_EVENTS, replace=False))
    k = idx.size
    L = bucket_length(k)  # padded length: spans of similar event counts share one compile
    x, y, tau, w = (np.zeros(L, np.float32) for _ in range(4))
    # Sub-pixel jitter, as in the per-window solve (integer coordinates make the contrast a
    # staircase in sub-pixel displacements).
    x[:k] = events.x[idx] + rng.uniform(-0.5, 0.5, k)
    y[:k] = events.y[idx] + rng.uniform(-0.5, 0.5, k)
    tau[:k] = (events.t[idx] - begin) / D  # float64 relative time first, then float32
    w[:k] = 1.0  # a count image (see `interframe_motion`); 0 marks padding
    n = len(u0)
    tau_ref = np.array([0.5 * n], np.float32)
    # Canvas border: the largest move of any event to the span middle, plus slack for the
    # refinement, rounded up to a power of two times 8 px (few distinct compiles).
    grid = np.linspace(0.0, n, 8 * n + 1)
    p = np.asarray(_span_positions(jnp.asarray(u0, jnp.float32), jnp.asarray(grid, jnp.float32)))
    reach = float(np.max(np.abs(p - p[len(grid) // 2]))) + 8.0 + _SPAN_RADIUS
    margin = 8.0 * 2 ** math.ceil(math.log2(max(reach, 8.0) / 8.0))
    canvas = _contrast.make_canvas(tuple(events.sensor_size), margin=margin)
    args = (x, y, tau, w, tau_ref)
    u = jnp.asarray(u0, jnp.float32)
    for sigma in SPAN_SIGMAS:
        u, _ = _refine_stage(u, *args, jnp.float32(sigma), canvas, SPAN_STEPS)
    last = jnp.float32(SPAN_SIGMAS[-1])
    f0 = float(_span_loss_jit(jnp.asarray(u0, jnp.float32), *args, last, canvas))
    f1 = float(_span_loss_jit(u, *args, last, canvas))
    u = np.asarray(u, np.float64)
    if not (np.all(np.isfinite(u)) and np.isfinite(f1) and f1 <= f0):
        return u0, False, 0.0
    return u, True, (f1 / min(f0, -1e-12)) - 1.0


def interframe_shift(
    events: Events,
    t_a: float,
    t_b: float,
    *,
    config: KernelConfig | None = None,
    window_duration: float | None = None,
) -> tuple[float, float]:
    """`(dx, dy)` px, content displacement from `t_a` to `t_b` (s); see `interframe_motion`."""
    return interframe_motion(
        events, t_a, t_b, config=config, window_duration=window_duration
    ).shift
