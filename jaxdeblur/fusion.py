"""Frame fusion (paper section 3.3): align restored neighbouring frames to a reference, average.

For a reference frame `J` and a restored neighbour `I`:

1. **Event prediction.** The content displacement from `I`'s mid-exposure to `J`'s comes from
   contrast maximisation over the events between the two mid-exposure times
   (`interframe_motion`: the kernel estimator's vmapped per-window solve over the span padded
   by one window on each side, integrated by eq. 5, then refined by maximising the contrast
   of the whole span's events moved along the whole trajectory at once; see
   `interframe_motion` for the measured accuracy).
2. **SIFT, matched around the prediction.** OpenCV SIFT keypoints in 8-bit conversions of both
   images; each keypoint of `I`, moved by the prediction, is matched only to keypoints of `J`
   within `radius` px (best descriptor distance, Lowe's ratio test among those candidates,
   one-to-one).
3. **Homography by RANSAC** (`cv2.findHomography`, seeded with `cv2.setRNGSeed`).
4. **Refinement** (not in the paper; measured): the SIFT homography is refined by OpenCV's ECC
   image alignment (`cv2.findTransformECC`, homography model, started at the SIFT estimate).
   SIFT localisation alone left 0.5 to 1.5 px of error at the image corners on simulated
   160x120 restorations, and averaging images misaligned by that much LOST 0.2 to 4.5 dB; the
   refined homography was within 0.03 to 0.2 px of the truth and fusion gained 0.7 to 1.3 dB,
   near the 0.8 to 1.3 dB of fusing with the true shift.
5. **Warp** (`cv2.warpPerspective`, bicubic) with a validity mask (pixels whose bilinear
   footprint lies inside the neighbour), then the per-pixel **average** of the reference and
   the accepted neighbours that cover the pixel, the reference weighted `reference_weight`
   (default 2; the paper's plain average is 1). Why: two restorations that look alike can
   differ by several dB (measured: true-kernel restorations of consecutive frames, 37.7 and
   33.9 dB, identical gate statistics), and no symmetric check can tell which is the better
   one. With errors of equal size the weighted average keeps most of the gain (uncorrelated
   errors: -2.6 dB of error power instead of -3.0 dB for one neighbour), while a neighbour
   `r` times worse than the reference stops helping only at `r^2 > 2 w + 1` (5) instead of 3.

**Quality gate.** The paper reports that fusion makes results worse when ringing is severe. A
neighbour is used only if every check passes, in this order (the first failure is the
reason reported): enough SIFT matches within the radius; a RANSAC homography with at least
`min_inliers` inliers and an inlier RMS reprojection error of at most
`max_reprojection_error`; ECC refinement converges and the refined homography still fits
the SIFT inliers (RMS at most `max_refinement` px); the homography's translation at the image
centre agrees with the event prediction within `max_prediction_error` px; the warped
neighbour covers at least `min_overlap` of the frame; and it agrees with the reference where
both are valid:

- *total variation ratio* `TV(neighbour) / TV(reference)` on the overlap within `tv_range`
  (default 0.95 to 1.05). Both images show the same aligned content, so a clearly higher TV
  means ringing or amplified noise the reference does not have, a clearly lower one a blurrier
  neighbour (e.g. a frame passed through undeblurred).
- *difference ratio* `rms(neighbour - reference) / rms(one-pixel differences of the
  reference)` on the overlap at most `max_difference` (0.55): a neighbour further from the
  reference than that is misaligned, shows other content, or restores it differently.
- *consensus*: when several neighbours pass, one whose difference ratio exceeds `consensus`
  (1.6) times the smallest is dropped (good neighbours measured within 1.5x of each other).

The thresholds are a measured, conservative choice, not a guarantee. Calibration: 15
simulated 160x120 sequences (9 scikit-image sources, all four patterns, frame noise 0 to
0.01), each neighbour restored with its true kernel and with deliberately wrong ones (path
length 0.9 to 1.2x, rotated 20 degrees, too little regularisation, the blurred frame, uniform
noise); 465 fusions of a reference with two neighbours. With these defaults no fusion lost
more than 0.2 dB and the mean gain was +0.3 dB (the plain average with the same gate: losses
down to -0.48 dB for one neighbour). Wider TV or difference bounds keep more of the gains but
let in losses of up to 3 dB (a 20-degree kernel error on a texture changed TV by only 5 %).
`benchmarks/fusion.py` measures the result on sequences restored with estimated kernels.

**Held-out validation** (`benchmarks/fusion.py --gate`, `benchmarks/results/fusion_gate.md`:
10 sequences, 570 fusions of a reference with two neighbours): no fusion lost more than
0.2 dB (worst +0.00 dB; the plain average without the gate lost more than 0.2 dB in 252,
down to -45 dB); a neighbour was used in 63 of them, gaining +1.67 dB on average there (best
+3.96 dB). The bound holds off the calibration scenes, but the gate is too
conservative there: with both neighbours restored with their TRUE kernels it rejected them on
most of these scenes, where the plain average gained 1.2 to 2 dB. The checks that rejected
true-kernel neighbours (measured): fewer than `min_inliers` SIFT matches on a smooth noisy
scene (moon: 2 and 4 matches); the difference ratio on noisy frames (cat, noise 0.01: 0.70
and 0.85 against 0.55; the frame noise is not in its scale); the TV ratio on a spiral, whose
frames have different blur lengths (page: 1.08 and 1.16 against 1.05); the consensus check
(rocket: 1.82x against 1.6x). Not recalibrated yet: loosening any of these must be checked
against the wrong-kernel cases that the calibration saw them stop.

This is the imperative layer (OpenCV, host-side numpy); the event part calls the jitted
kernel-estimation core.
"""

import dataclasses
import functools
import math
import time
from collections.abc import Sequence
from typing import Any

import cv2
import equinox as eqx
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from . import _contrast
from ._errors import InputError
from ._estimate import KernelConfig, neighbour_prediction, estimate_kernel
from ._events import Events
from ._trajectory import position_in_interval, interval_displacements, quadratic_coefficients
from ._windows import bucket_length

#: Default window length of the inter-frame motion estimate, s: the kernel estimator's 8
#: windows on the simulator's default 40 ms exposure.
DEFAULT_WINDOW_DURATION = 5e-3


# ------------------------------------------------------------------------ inter-frame motion

#: Events used by the span refinement: a seeded uniform subset of the padded span's events
#: (measured on 160x120 sequences: 64k of ~300k events per 50 ms span).
SPAN_EVENTS = 65536
#: Smoothing of the span refinement's IWE, px, coarse to fine: a wide first stage widens the
#: basin (the per-window start can be several px off at the span's end), the narrow last one
#: lowers the bias the smoothing leaves (measured on 8 simulated 160x120 sequences: median /
#: max shift error 0.21 / 1.48 px ending at 1 px, 0.15 / 1.05 at 0.5 px, 0.13 / 0.94 px with
#: this schedule; 4x the events changed nothing, so the rest is bias, not sampling noise).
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
    t = (tau - k - 0.5)[:, None]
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


_span_loss_jit = eqx.filter_jit(_span_loss, compiler_options=_contrast.COMPILER_OPTIONS)


@functools.partial(eqx.filter_jit, compiler_options=_contrast.COMPILER_OPTIONS)
def _refine_stage(u0, x, y, tau, w, tau_ref, sigma, canvas: _contrast.Canvas, max_steps: int):
    """One smoothing stage of the span refinement (BFGS over all velocity samples at once);
    `sigma` is an array, so every stage runs one compiled program. Returns `(u, steps)`; `u`
    is the start unless the solve is finite and lowers the loss."""

    def loss(u, _):
        return _span_loss(u, x, y, tau, w, tau_ref, sigma, canvas)

    # Scale by the curvature along a 1 px change of the first interval (it moves almost
    # every event by 1 px), so the solver's unit initial Hessian is about right.
    e = jnp.zeros_like(u0).at[0, 0].set(1.0)
    f0, fp, fm = loss(u0, None), loss(u0 + e, None), loss(u0 - e, None)
    curv = jnp.maximum(jnp.abs(fp + fm - 2.0 * f0), 1e-6 * jnp.abs(f0) + 1e-12)
    sol = optx.minimise(
        lambda v, a: loss(v, a) / curv, optx.BFGS(rtol=1e-5, atol=1e-3), u0, max_steps=max_steps,
        throw=False,
    )
    ok = jnp.all(jnp.isfinite(sol.value)) & (loss(sol.value, None) <= f0)
    return jnp.where(ok, sol.value, u0), sol.stats["num_steps"]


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
    3. **Span refinement** (not in the paper; measured): per-window solves constrain only each
       window's displacement, so their errors add up along the span (0.2 to 0.5 px per 5 ms
       window on simulated 160x120 sequences; 1 to 4 px over 50 ms). The refinement maximises
       the contrast of one count image of the span's events (a seeded subset of
       `SPAN_EVENTS`), every event moved back along the whole eq. 5 trajectory, over all
       velocity samples at once (BFGS, smoothing `SPAN_SIGMAS` coarse to fine): events from
       both ends of the span must land on the same edges, which pins the end-to-end
       displacement. A count image, not polarity: on a turning path the same edge fires with
       both polarities, which cancel in a polarity image (measured on 6 simulated sequences:
       median / max error 0.21 / 1.5 px with counts, 1.5 / 45 px with polarities, 0.8 / 4.1 px
       with one image per polarity).

    Measured against the simulator's truth (3-frame sequences, 50 ms between mid-exposures,
    default `KernelConfig()`; `benchmarks/fusion.py --shifts`, results in
    `benchmarks/results/fusion_shifts_*.md`): on the 8 sequences the settings were chosen on
    (160x120, ~25 px of path) the error went from median 0.57 / max 2.56 px (the per-window
    estimate over the two mid-exposures alone) to 0.11 / 0.73 px; on 10 held-out pairs (other
    images, another seed) from 0.59 / 2.25 px to 0.13 / 0.32 px; at 320x240 (~50 px of path)
    on 8 held-out pairs from 0.34 / 0.77 px to 0.09 / 0.19 px. Known failures: a span the
    estimator's motion test calls still gets a zero shift (two held-out spirals: 3.6 px off);
    on a scene of large uniform regions with few events (colorwheel, 41k events in 3 frames)
    the per-window estimate was already 45 to 77 px off and the refinement left 35 to 62 px
    (the gate kept the unfused frames). The shift only centres the SIFT search in `fuse`, whose gate
    checks it against the images.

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
    # between windows, not on the one-sided end fits (measured: the end windows carried the
    # largest errors).
    before = int(events.t[0] <= lo - D)
    after = int(events.t[-1] >= hi + D)
    begin, end = lo - before * D, hi + after * D
    n = m + before + after
    # The kernel estimator over the span, as for an exposure: same windows, solves, velocity
    # fit and eq. 5 integration, so the two stay in step.
    est = estimate_kernel(events, begin, end, config=dataclasses.replace(config, n_windows=n))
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
        # Only where the estimator saw motion. Started from the windows' own solves where it
        # saw none, the refinement also "found" motion in the background noise of a still
        # scene (measured: a 15 px shift at 11 % more contrast than zero motion), though it
        # also recovered a real spiral span the motion test had called still (0.12 px from
        # its 3.6 px shift): no threshold on that gain is measured to be safe yet.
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


# ------------------------------------------------------------------------------------ fusion


@dataclasses.dataclass(frozen=True)
class NeighbourReport:
    """What `fuse` did with one neighbour.

    Attributes:
        index: position in the `neighbours` argument.
        used: whether it entered the average.
        reason: "used", or the first check it failed, in words.
        predicted_shift: `(dx, dy)` px, the event prediction (neighbour -> reference).
        keypoints: SIFT keypoints in the neighbour (the reference's are in `FusionResult`).
        matches: matches within `radius` of the prediction.
        inliers: RANSAC inliers (0 without a homography).
        reprojection_error: RMS over the inliers of the SIFT homography, px (NaN without one).
        homography: `[3, 3]` SIFT + RANSAC homography, neighbour -> reference px (None if none).
        refined_homography: `[3, 3]` after ECC refinement (None if not refined).
        refinement: RMS error of the refined homography on the SIFT inliers, px (NaN if not
            refined).
        ecc: ECC correlation coefficient at convergence (NaN if not refined).
        measured_shift: `(dx, dy)` px, translation of the final homography at the image centre.
        prediction_error: `|measured_shift - predicted_shift|`, px.
        overlap: fraction of the frame the warped neighbour covers.
        tv_ratio: total variation of the warped neighbour over the reference's, on the overlap.
        difference_ratio: `rms(neighbour - reference)` over the rms one-pixel difference of the
            reference, on the overlap.
    """

    index: int
    used: bool
    reason: str
    predicted_shift: tuple[float, float]
    keypoints: int = 0
    matches: int = 0
    inliers: int = 0
    reprojection_error: float = math.nan
    homography: np.ndarray | None = None
    refined_homography: np.ndarray | None = None
    refinement: float = math.nan
    ecc: float = math.nan
    measured_shift: tuple[float, float] = (math.nan, math.nan)
    prediction_error: float = math.nan
    overlap: float = math.nan
    tv_ratio: float = math.nan
    difference_ratio: float = math.nan

    def to_report(self) -> dict[str, Any]:
        """JSON-able (NaN becomes None)."""

        def fl(v):
            return None if v is None or not np.isfinite(v) else float(v)

        def mat(h):
            return None if h is None else [[float(v) for v in row] for row in h]

        return {
            "index": self.index,
            "used": self.used,
            "reason": self.reason,
            "predicted_shift_px": [float(v) for v in self.predicted_shift],
            "keypoints": self.keypoints,
            "matches": self.matches,
            "inliers": self.inliers,
            "reprojection_error_px": fl(self.reprojection_error),
            "homography": mat(self.homography),
            "refined_homography": mat(self.refined_homography),
            "refinement_px": fl(self.refinement),
            "ecc": fl(self.ecc),
            "measured_shift_px": [fl(v) for v in self.measured_shift],
            "prediction_error_px": fl(self.prediction_error),
            "overlap": fl(self.overlap),
            "tv_ratio": fl(self.tv_ratio),
            "difference_ratio": fl(self.difference_ratio),
        }


@dataclasses.dataclass(frozen=True)
class FusionResult:
    """Result of `fuse`.

    Attributes:
        image: `[h, w]` or `[h, w, 3]` float32 in [0, 1], the fused frame (equal to the
            reference, as float32, when no neighbour is used).
        count: `[h, w]` int32, frames averaged at each pixel (1 = the reference alone).
        neighbours: one `NeighbourReport` per neighbour, in input order.
        reference_keypoints: SIFT keypoints found in the reference.
        timings: s per stage (`sift`, `match`, `homography`, `refine`, `warp`, `gate`, `total`).
        neighbour_frames: frame numbers of the neighbours (`fuse_sequence`), else None.
    """

    image: np.ndarray
    count: np.ndarray
    neighbours: tuple[NeighbourReport, ...]
    reference_keypoints: int
    timings: dict[str, float]
    neighbour_frames: tuple[int, ...] | None = None

    @property
    def used(self) -> tuple[int, ...]:
        """Indices of the neighbours that entered the average."""
        return tuple(r.index for r in self.neighbours if r.used)

    def to_report(self) -> dict[str, Any]:
        frames = self.neighbour_frames
        return {
            "used": list(self.used),
            "neighbour_frames": None if frames is None else list(frames),
            "used_frames": None if frames is None else [frames[i] for i in self.used],
            "reference_keypoints": self.reference_keypoints,
            "neighbours": [r.to_report() for r in self.neighbours],
            "mean_frames_per_pixel": float(self.count.mean()),
            "timings_s": {k: float(v) for k, v in self.timings.items()},
        }


def _as_image(img, what: str) -> np.ndarray:
    a = np.asarray(img)
    if a.dtype == np.uint8 or a.dtype == np.uint16:
        a = a.astype(np.float32) / np.iinfo(a.dtype).max
    elif a.dtype.kind != "f":
        raise InputError(f"fuse: {what} must be a float image in [0, 1] (or uint8/uint16), got {a.dtype}")
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise InputError(f"fuse: {what} must be [h, w] or [h, w, 3], got shape {a.shape}")
    if min(a.shape[:2]) < 8:
        raise InputError(f"fuse: {what} is too small ({a.shape})")
    if not np.all(np.isfinite(a)):
        raise InputError(f"fuse: {what} contains NaN or inf")
    return a.astype(np.float32)


def _grey(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img


def _to_8bit(grey: np.ndarray) -> np.ndarray:
    return np.round(np.clip(grey, 0.0, 1.0) * 255.0).astype(np.uint8)


def _sift(img8: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`[n, 2]` keypoint positions (x, y) px and `[n, 128]` float32 descriptors."""
    kp, des = cv2.SIFT_create().detectAndCompute(img8, None)
    pts = np.array([k.pt for k in kp], np.float64).reshape(-1, 2)
    des = np.zeros((0, 128), np.float32) if des is None else des.astype(np.float32)
    return pts, des


def _match(pn, dn, pr, dr, shift, radius: float, ratio: float) -> np.ndarray:
    """`[m, 2]` index pairs (neighbour, reference): for each neighbour keypoint moved by
    `shift`, the reference keypoint within `radius` px with the nearest descriptor, kept if
    it passes the ratio test against the second nearest within the radius (or is the only
    candidate) and no other neighbour keypoint claims it with a nearer descriptor."""
    if len(pn) == 0 or len(pr) == 0:
        return np.zeros((0, 2), np.int64)
    q = pn + np.asarray(shift, np.float64)[None]
    near = np.sum((q[:, None, :] - pr[None, :, :]) ** 2, axis=-1) <= radius**2
    d2 = np.sum(dn**2, 1)[:, None] + np.sum(dr**2, 1)[None] - 2.0 * (dn @ dr.T)
    dist = np.where(near, np.sqrt(np.maximum(d2, 0.0)), np.inf)
    order = np.argsort(dist, axis=1, kind="stable")
    rows = np.arange(len(pn))
    best = order[:, 0]
    d1 = dist[rows, best]
    second = dist[rows, order[:, 1]] if dist.shape[1] > 1 else np.full(len(pn), np.inf)
    ok = np.isfinite(d1) & ((d1 < ratio * second) | ~np.isfinite(second))
    cand = np.flatnonzero(ok)
    # One-to-one: a reference keypoint goes to the neighbour keypoint nearest in descriptor.
    cand = cand[np.lexsort((cand, d1[cand]))]
    _, first = np.unique(best[cand], return_index=True)
    keep = np.sort(cand[first])
    return np.stack([keep, best[keep]], axis=1)


def _apply(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    p = np.concatenate([pts, np.ones((len(pts), 1))], axis=1) @ h.T
    return p[:, :2] / p[:, 2:3]


def _tv(g: np.ndarray, mask: np.ndarray) -> float:
    gx = np.diff(g, axis=1)[:-1, :]
    gy = np.diff(g, axis=0)[:, :-1]
    return float(np.sum(np.sqrt(gx**2 + gy**2)[mask[:-1, :-1]]))


def fuse(
    reference,
    neighbours: Sequence,
    predicted_shifts: Sequence,
    *,
    radius: float = 10.0,
    min_inliers: int = 10,
    max_reprojection_error: float = 1.5,
    max_prediction_error: float | None = None,
    max_refinement: float = 2.0,
    min_overlap: float = 0.25,
    tv_range: tuple[float, float] = (0.95, 1.05),
    max_difference: float = 0.55,
    consensus: float = 1.6,
    ratio: float = 0.8,
    ransac_threshold: float = 2.0,
    refine: bool = True,
    gate: bool = True,
    reference_weight: float = 2.0,
    seed: int = 0,
) -> FusionResult:
    """Fuse restored neighbouring frames onto a restored reference frame.

    Args:
        reference: `[h, w]` or `[h, w, 3]` float in [0, 1] (uint8/uint16 are scaled).
        neighbours: images of the reference's shape (restored neighbouring frames).
        predicted_shifts: per neighbour, `(dx, dy)` px, the event-predicted displacement of the
            content from the neighbour to the reference (content at `x` in the neighbour is at
            `x + shift` in the reference): `interframe_shift(events, t_mid_neighbour,
            t_mid_reference)`.
        radius: SIFT matches are searched within this many px of the predicted position.
        min_inliers: fewest matches and RANSAC inliers.
        max_reprojection_error: largest RMS inlier reprojection error of the SIFT homography, px.
        max_prediction_error: largest distance between the final homography's translation at
            the image centre and the prediction, px (default `radius`).
        max_refinement: largest RMS distance of the ECC-refined homography from the SIFT
            inliers' matches, px.
        min_overlap: smallest fraction of the frame the warped neighbour must cover.
        tv_range: accepted range of the total-variation ratio (neighbour / reference).
        max_difference: largest rms difference from the reference, in units of the
            reference's rms one-pixel difference.
        consensus: with several neighbours passing every other check, one whose difference
            ratio exceeds `consensus` times the smallest is not used.
        ratio: Lowe's ratio test among the candidates within the radius.
        ransac_threshold: RANSAC inlier threshold, px.
        refine: refine the SIFT homography by ECC (False: the paper's SIFT-only alignment).
        gate: apply the quality gate (False: use every neighbour that has a homography, as in
            the paper; for comparison).
        reference_weight: weight of the reference in the per-pixel average (each used
            neighbour weighs 1); 1 is the paper's plain average.
        seed: RANSAC seed (`cv2.setRNGSeed`), so results are reproducible.

    Returns:
        A `FusionResult` (image, per-pixel frame count, one report per neighbour).

    Raises:
        InputError: images of the wrong type or shape, or a shift count that does not match.
    """
    clock = time.perf_counter
    t_start = clock()
    ref = _as_image(reference, "reference")
    nbs = [_as_image(n, f"neighbour {i}") for i, n in enumerate(neighbours)]
    shifts = np.asarray(predicted_shifts, np.float64).reshape(-1, 2) if len(nbs) else np.zeros((0, 2))
    if len(shifts) != len(nbs):
        raise InputError(f"fuse: {len(nbs)} neighbours but {len(shifts)} predicted shifts")
    if not np.all(np.isfinite(shifts)):
        raise InputError("fuse: predicted shifts must be finite")
    for i, n in enumerate(nbs):
        if n.shape != ref.shape:
            raise InputError(f"fuse: neighbour {i} has shape {n.shape}, the reference {ref.shape}")
    if max_prediction_error is None:
        max_prediction_error = radius
    h, w = ref.shape[:2]
    timings = dict.fromkeys(("sift", "match", "homography", "refine", "warp", "gate"), 0.0)

    t0 = clock()
    g_ref = _grey(ref)
    p_ref, d_ref = _sift(_to_8bit(g_ref))
    timings["sift"] += clock() - t0
    ones = np.ones((h, w), np.float32)
    centre = np.array([[(w - 1) / 2.0, (h - 1) / 2.0]])
    # Reference one-pixel differences (the scale of the difference check).
    dx_ref = np.diff(g_ref, axis=1)[:-1, :]
    dy_ref = np.diff(g_ref, axis=0)[:, :-1]
    if not reference_weight > 0:
        raise InputError(f"fuse: reference_weight must be > 0, got {reference_weight}")
    acc = float(reference_weight) * ref.astype(np.float64)
    count = np.ones((h, w), np.int32)
    reports: list[NeighbourReport] = []
    candidates = []  # (report position, warped image, valid mask, difference ratio)
    for i, (nb, shift) in enumerate(zip(nbs, shifts)):
        pred = (float(shift[0]), float(shift[1]))
        info: dict[str, Any] = {"index": i, "predicted_shift": pred}

        def done(reason, used=False, **kw):
            reports.append(NeighbourReport(used=used, reason=reason, **{**info, **kw}))

        t0 = clock()
        g_nb = _grey(nb)
        p_nb, d_nb = _sift(_to_8bit(g_nb))
        t1 = clock()
        m = _match(p_nb, d_nb, p_ref, d_ref, shift, radius, ratio)
        t2 = clock()
        timings["sift"] += t1 - t0
        timings["match"] += t2 - t1
        info.update(keypoints=len(p_nb), matches=len(m))
        if len(m) < max(4, min_inliers if gate else 4):
            done(f"too few SIFT matches within {radius:g} px of the event prediction "
                 f"({len(m)} < {max(4, min_inliers if gate else 4)})")
            continue
        src, dst = p_nb[m[:, 0]], p_ref[m[:, 1]]
        cv2.setRNGSeed(int(seed))
        H, inl = cv2.findHomography(
            src.astype(np.float32), dst.astype(np.float32), cv2.RANSAC, ransac_threshold,
            maxIters=2000, confidence=0.999,
        )
        timings["homography"] += clock() - t2
        if H is None or not np.all(np.isfinite(H)):
            done("RANSAC found no homography")
            continue
        inl = inl.ravel().astype(bool)
        rep = float(np.sqrt(np.mean(np.sum((_apply(H, src[inl]) - dst[inl]) ** 2, axis=1))))
        info.update(inliers=int(inl.sum()), reprojection_error=rep, homography=H)
        if gate and inl.sum() < min_inliers:
            done(f"too few RANSAC inliers ({int(inl.sum())} < {min_inliers})")
            continue
        if gate and rep > max_reprojection_error:
            done(f"reprojection error {rep:.2f} px > {max_reprojection_error:g} px")
            continue
        final = H
        if refine:
            t3 = clock()
            try:
                # ECC estimates the map from reference to neighbour coordinates.
                cc, W = cv2.findTransformECC(
                    g_ref.astype(np.float32), g_nb.astype(np.float32),
                    np.linalg.inv(H).astype(np.float32), cv2.MOTION_HOMOGRAPHY,
                    (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-6), None, 3,
                )
                refined = np.linalg.inv(W.astype(np.float64))
                refined /= refined[2, 2]
                ok = bool(np.all(np.isfinite(refined)))
            except cv2.error:
                ok, cc = False, math.nan
            timings["refine"] += clock() - t3
            if not ok:
                if gate:
                    done("ECC refinement did not converge")
                    continue
            else:
                # The refinement must stay consistent with the SIFT inliers (it corrects the
                # SIFT homography's extrapolation, which can be several px off at the corners;
                # an ECC run that slid into another optimum no longer fits the inliers).
                move = float(np.sqrt(np.mean(np.sum((_apply(refined, src[inl]) - dst[inl]) ** 2, axis=1))))
                info.update(refined_homography=refined, refinement=move, ecc=float(cc))
                if gate and move > max_refinement:
                    done(f"the ECC-refined homography misses the SIFT inliers by {move:.2f} px RMS "
                         f"(> {max_refinement:g} px)")
                    continue
                final = refined
        measured = _apply(final, centre)[0] - centre[0]
        err = float(np.hypot(*(measured - np.asarray(pred))))
        info.update(measured_shift=(float(measured[0]), float(measured[1])), prediction_error=err)
        if gate and err > max_prediction_error:
            done(f"homography translation is {err:.2f} px from the event prediction "
                 f"(> {max_prediction_error:g} px)")
            continue
        t4 = clock()
        warped = cv2.warpPerspective(nb, final, (w, h), flags=cv2.INTER_CUBIC,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        support = cv2.warpPerspective(ones, final, (w, h), flags=cv2.INTER_LINEAR,
                                      borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        # Bicubic reaches one pixel further than bilinear: keep pixels whose whole footprint
        # lies inside the neighbour.
        valid = cv2.erode((support > 0.999).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        timings["warp"] += clock() - t4
        t5 = clock()
        overlap = float(valid.mean())
        info.update(overlap=overlap)
        if gate and overlap < min_overlap:
            done(f"the warped neighbour covers {overlap:.0%} of the frame (< {min_overlap:.0%})")
            continue
        g_w = _grey(warped)
        inner = valid[:-1, :-1] & valid[1:, :-1] & valid[:-1, 1:]
        tv_ref = _tv(g_ref, valid)
        tv_r = _tv(g_w, valid) / tv_ref if tv_ref > 0 else math.inf
        scale = float(np.sqrt(0.5 * np.mean((dx_ref**2 + dy_ref**2)[inner]))) if inner.any() else 0.0
        diff = float(np.sqrt(np.mean((g_w - g_ref)[valid] ** 2))) if valid.any() else math.inf
        diff_r = diff / scale if scale > 0 else math.inf
        info.update(tv_ratio=tv_r, difference_ratio=diff_r)
        timings["gate"] += clock() - t5
        if gate and not (tv_range[0] <= tv_r <= tv_range[1]):
            what = "ringing or noise" if tv_r > tv_range[1] else "blur"
            done(f"total variation {tv_r:.3f}x the reference's, outside [{tv_range[0]:g}, "
                 f"{tv_range[1]:g}] (the neighbour shows {what} the reference does not)")
            continue
        if gate and diff_r > max_difference:
            done(f"differs from the reference by {diff_r:.2f}x its one-pixel difference "
                 f"(> {max_difference:g}): misaligned or other content")
            continue
        candidates.append((len(reports), warped, valid, diff_r))
        done("used", used=True)

    if gate and len(candidates) > 1:
        # Consensus: good neighbours differ from the reference by similar amounts (measured:
        # within 1.5x of each other); one much further off than the closest is worse.
        d_min = min(c[3] for c in candidates)
        closest = next(reports[c[0]].index for c in candidates if c[3] == d_min)
        for c in candidates:
            if c[3] > consensus * d_min:
                reports[c[0]] = dataclasses.replace(
                    reports[c[0]], used=False,
                    reason=f"differs from the reference {c[3] / d_min:.2f}x as much as neighbour "
                    f"{closest} does (> {consensus:g}x)",
                )
        candidates = [c for c in candidates if reports[c[0]].used]
    for _, warped, valid, _ in candidates:
        vm = valid if warped.ndim == 2 else valid[..., None]
        acc += np.where(vm, warped, 0.0)
        count += valid

    weight = (count - 1) + float(reference_weight)
    weight = weight if ref.ndim == 2 else weight[..., None]
    image = ref.copy() if not candidates else np.clip(acc / weight, 0.0, 1.0).astype(np.float32)
    timings["total"] = clock() - t_start
    return FusionResult(
        image=image, count=count, neighbours=tuple(reports), reference_keypoints=len(p_ref),
        timings=timings,
    )


# ---------------------------------------------------------------------------- sequences


def sequence_shifts(
    events: Events,
    mid_times: Sequence[float],
    *,
    config: KernelConfig | None = None,
    window_duration: float | None = None,
) -> list[InterframeMotion]:
    """Inter-frame motion between consecutive mid-exposure times (`len(mid_times) - 1`
    estimates); `neighbour_shift` composes them. A pair the events do not cover (no events
    between the two times, or outside the packet) gets None instead of an estimate."""
    t = [float(v) for v in mid_times]
    out: list[InterframeMotion | None] = []
    for a, b in zip(t[:-1], t[1:]):
        try:
            out.append(interframe_motion(events, a, b, config=config, window_duration=window_duration))
        except InputError:
            out.append(None)
    return out


def neighbour_shift(
    consecutive: Sequence[InterframeMotion | None], j: int, i: int
) -> tuple[float, float] | None:
    """Content displacement from frame `j`'s mid-exposure to frame `i`'s, summed from the
    consecutive estimates of `sequence_shifts` (`consecutive[m]`: frame `m` -> `m + 1`);
    None if a pair on the way has no estimate."""
    total = np.zeros(2)
    lo, hi = min(i, j), max(i, j)
    for m in range(lo, hi):
        if consecutive[m] is None:
            return None
        total += np.asarray(consecutive[m].shift)
    total = total if j < i else -total
    return (float(total[0]), float(total[1]))


def _pair_motion(events, t_a, t_b, motions, config, window_duration):
    """Cached `interframe_motion` between two mid-exposure times, None where the events do
    not cover the pair (the cache key is the pair of times, so it is shared by calls that see
    different slices of one recording)."""
    key = (float(t_a), float(t_b))
    if motions is not None and key in motions:
        return motions[key]
    try:
        m = interframe_motion(events, t_a, t_b, config=config, window_duration=window_duration)
    except InputError:
        m = None
    if motions is not None:
        motions[key] = m
    return m


def fuse_frame(
    index: int,
    images: Sequence,
    mid_times: Sequence[float],
    events: Events,
    *,
    k: int = 1,
    config: KernelConfig | None = None,
    window_duration: float | None = None,
    skip: Sequence[bool] | None = None,
    frame_scale: float = 1.0,
    motions: dict | None = None,
    frame_offset: int = 0,
    **fuse_options,
) -> FusionResult:
    """Fuse the `k` neighbours on each side onto frame `index` of a window of restored frames
    (the per-frame entry of a streaming loop; `fuse_sequence` is this for every frame).

    Only the frames `index - k .. index + k` of `images` (those that exist) and the events
    between their mid-exposures are used, so a rolling window of frames gives the same result
    as the whole sequence provided `events` covers the window's frames from the first one's
    exposure start to the last one's exposure end (`interframe_motion` pads each pair's span
    by one window, under half an exposure, where the events reach; with less, the pads and so
    the shifts can differ).

    Args:
        index: position of the reference frame in `images`.
        images: restored frames in time order, one shape (a window of a recording, or all).
        mid_times: their mid-exposure times, s (event clock).
        events: the packet covering them (see above).
        k: neighbours per side (`--fuse K`).
        config, window_duration: of the inter-frame motion estimate (`interframe_motion`).
        skip: per frame of `images`, True to keep it out as a neighbour (e.g. frames passed
            through undeblurred); the reference is fused onto whatever its flag.
        frame_scale: frame px per event px (hybrid rigs); the event shifts are scaled by it.
        motions: a dict to cache the consecutive inter-frame estimates in, keyed by the pair
            of mid-exposure times `(t_m, t_{m+1})` (value: `InterframeMotion`, or None where
            the events do not cover the pair). Pass the same dict to every call of a streaming
            loop so each pair is estimated once; delete keys older than the window to bound it.
        frame_offset: added to the positions in `neighbour_frames` (the recording's frame
            number of `images[0]`).
        fuse_options: passed to `fuse` (radius, gate settings, seed, ...).

    Returns:
        A `FusionResult`; `neighbour_frames` are the neighbours passed to `fuse` (plus
        `frame_offset`), in order `index - k .. index - 1, index + 1 .. index + k`: those that
        exist, are not skipped and are connected to the reference by events.
    """
    n = len(images)
    if len(mid_times) != n:
        raise InputError(f"fuse_frame: {n} images but {len(mid_times)} mid-exposure times")
    if not 0 <= int(index) < n:
        raise InputError(f"fuse_frame: index {index} is outside the {n} frames")
    if k < 0:
        raise InputError(f"fuse_frame: k must be >= 0, got {k}")
    i = int(index)
    skip = [False] * n if skip is None else [bool(v) for v in skip]
    if len(skip) != n:
        raise InputError(f"fuse_frame: {n} images but {len(skip)} skip flags")
    t = [float(v) for v in mid_times]
    motions = {} if motions is None else motions
    lo, hi = max(0, i - k), min(n - 1, i + k)
    steps = [None] * max(n - 1, 0)
    for m in range(lo, hi):
        steps[m] = _pair_motion(events, t[m], t[m + 1], motions, config, window_duration)
    js = [j for j in range(lo, hi + 1) if j != i and not skip[j]]
    # Neighbours the events cannot connect to frame i are left out.
    js = [j for j in js if neighbour_shift(steps, j, i) is not None]
    shifts = [tuple(frame_scale * np.asarray(neighbour_shift(steps, j, i))) for j in js]
    res = fuse(images[i], [images[j] for j in js], shifts, **fuse_options)
    return dataclasses.replace(res, neighbour_frames=tuple(j + int(frame_offset) for j in js))


def fuse_sequence(
    images: Sequence,
    mid_times: Sequence[float],
    events: Events,
    *,
    k: int = 1,
    config: KernelConfig | None = None,
    window_duration: float | None = None,
    skip: Sequence[bool] | None = None,
    frame_scale: float = 1.0,
    **fuse_options,
) -> list[FusionResult]:
    """Fuse the `k` neighbours on each side onto every frame of a restored sequence
    (`fuse_frame` for every frame, each consecutive pair's motion estimated once).

    Args:
        images: restored frames, in time order, one shape.
        mid_times: `[n]` mid-exposure times, s (event clock).
        events: the packet covering `mid_times[0]` to `mid_times[-1]` (and ideally the first
            frame's exposure start to the last one's end: see `fuse_frame`).
        k: neighbours per side (`--fuse K`).
        config, window_duration: of the inter-frame motion estimate (`interframe_motion`).
        skip: per frame, True to keep it out of every fusion as a neighbour (e.g. frames
            passed through undeblurred); it is still fused onto as a reference.
        frame_scale: frame px per event px (hybrid rigs); the event shifts are scaled by it.
        fuse_options: passed to `fuse` (radius, gate settings, seed, ...).

    Returns:
        One `FusionResult` per frame; its `neighbour_frames` are the frames passed as
        neighbours, in order `i - k .. i - 1, i + 1 .. i + k` (those that exist, are not
        skipped and are connected to frame `i` by events), and `neighbours[m]` reports on
        `neighbour_frames[m]`.
    """
    n = len(images)
    if len(mid_times) != n:
        raise InputError(f"fuse_sequence: {n} images but {len(mid_times)} mid-exposure times")
    if k < 0:
        raise InputError(f"fuse_sequence: k must be >= 0, got {k}")
    motions: dict = {}
    return [
        fuse_frame(i, images, mid_times, events, k=k, config=config,
                   window_duration=window_duration, skip=skip, frame_scale=frame_scale,
                   motions=motions, **fuse_options)
        for i in range(n)
    ]
