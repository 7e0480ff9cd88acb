"""Settings of the kernel estimator (`KernelConfig`), shared by every estimation stage."""

import dataclasses
import typing

import equinox as eqx

from . import _contrast
from ._custom_types import Array, Float, float32_scalar
from ._lag import LAG_MODES
from ._motion import AbstractMotionModel, Translation
from ._trajectory import TAPERS

SOLVERS = ("bfgs", "nonlinear_cg", "least_squares")
IMAGES = ("polarity", "count")
INITS = ("correlation", "grid")
TRAJECTORIES = ("paper", "joint")


_f32 = float32_scalar


@typing.final
class KernelConfig(eqx.Module):
    """Settings of the kernel estimator (a final module: do not subclass).

    Shape-setting and discrete fields are static (a change recompiles); continuous ones are
    float32 arrays (they can be swept under `vmap` or differentiated without recompiling).

    Attributes:
        n_windows: `N`, number of windows per exposure (static).
        window_length: `T / D` (1 = windows tile the exposure; > 1 overlap; longer windows
            average sub-pixel artefacts better but bend more on turning paths; the default:
            docs/calibration.md#window_length).
        max_events: cap on events per window, seeded uniform subsample; `None` = no cap
            (static: it bounds the padded length).
        round_down: pad windows to the bucket length at or below the busiest window's count,
            subsampling the windows above it (`make_windows`), rather than up to the next
            bucket (static).
        seed: seed of the subsample and of the sub-pixel jitter (static).
        image: `"polarity"` (the paper's eq. 2) or `"count"` (static).
        objective: `"variance"` (the paper's) or `"gradient"` (gradient magnitude) (static).
        solver: `"bfgs"`, `"nonlinear_cg"` or `"least_squares"` (Levenberg-Marquardt with the
            loss's gradient as residual: a damped Newton method, which heads for the nearest
            stationary point, so with `solve_scale > 1` it only does the refinement and the
            coarse solve is BFGS) (static).
        sigma: Gaussian smoothing of the IWE, px.
        smoothing_radius: half-width of the smoothing kernel, px (static).
        fov_taper: warped events are weighted down to 0 over this many px at the sensor's
            border (`_contrast.fov_weights`: the field of view's edge does not move with the
            content and pulls weakly constrained components towards zero; docs/calibration.md#fov_taper); 0 = off
            (static).
        jitter: seeded uniform sub-pixel jitter of +-0.5 px on event coordinates (static).
        max_displacement: largest displacement per window the initialisation covers, px per
            axis (static: it sets the search range and the canvas border).
        init: `"correlation"` (FFT cross-correlation of the two half-windows: every candidate
            on the grid-search canvas at once) or `"grid"` (the contrast evaluated on a grid
            of `grid_step` px) (static).
        solve_scale: sensor px per px of the canvas of the local solve (static). Above 1, the
            solve runs on that coarser canvas (up to `max_steps`) and a full-resolution
            refinement of up to `refine_steps` follows; 1 = one full-resolution solve.
        refine_steps: step budget of the full-resolution refinement (static; 0 = none).
        coarse_events: events per window (a subset spread over the window) in the coarse
            solve (static); the refinement uses them all.
        grid_scale: sensor px per px of the canvas of the start (either init) (static).
        grid_step: spacing of the candidate displacements of `init="grid"`, px (static).
        grid_events: events per window (a subset spread over the window) for the start, the
            curvature probe and the motion evidence (static).
        grid_sigma: smoothing of the start's IWE, sensor px.
        grid_smoothing_radius: half-width of that smoothing kernel, grid px (static).
        max_steps: step budget of the first (coarse) solve per window (static); a vmapped
            solve runs until its slowest window stops.
        rtol, atol: solver tolerances (static). `atol` is in px: a solve stops when an
            accepted step moves less than about `atol` (the float32 contrast is noise below
            about 0.01 px, where a tighter tolerance only spends steps backtracking;
            docs/calibration.md#rtol-and-atol).
        consistency: run the consistency pass (static).
        taper: time weighting of the events in a window, `"none"`, `"triangle"` or `"hann"`
            (static); with `window_length` above 1 it keeps windows long (more events, more of
            the motion) while weighting the centre.
        midpoint_correction: turn each window's linear-warp estimate into the velocity at its
            centre before the quadratic fit (`_trajectory.point_velocities`) (static).
        max_resolve: most windows re-solved by the consistency pass (static; the furthest
            from their neighbours' prediction first).
        window_batch: windows solved together, in one `vmap`, in each pass of the solve
            (static; `_solve.solve_passes`). Each window's solution is the same whatever the
            batch, to the solver's tolerance (a solve at its step limit can change its result
            code); the time differs. `None`: 2 on a CPU (a vmapped solve runs as many steps as
            its slowest window, so small batches waste less; with 1, a frame solved alone and
            in a batch of frames differ in float rounding), every window on an accelerator
            (docs/calibration.md#window_batch).
        consistency_tolerance: a window is re-solved when it is further than
            `consistency_tolerance + consistency_relative * |prediction|` px from the
            interpolation of its neighbours.
        consistency_relative: see `consistency_tolerance`.
        min_events: windows with fewer valid events are `too_few_events`.
        trajectory_stiffness: `lambda` of the curvature-weighted fit of the windows'
            displacements (host side, `curvature_weighted_fit`): minimise `sum_i (u_i - e_i)'
            W_i (u_i - e_i) + lambda sum_k |F(c_k) u_k|^2`, `e_i` the window's estimate, `W_i`
            its `curvature` divided by the largest eigenvalue (1 along the best-determined
            direction), `F(c_k)` the turning-motion filter of axis `k` (zero on circles,
            linearly growing spirals and sinusoids turning `arccos c_k` per window; the
            fourth difference at no turn), `c_k` fitted too (then each window reweighted by
            how far the model leaves it: `ROBUST_PASSES`). An inner window sits in up to
            five filter rows (squared coefficients summing to 70 at no turn, 34 at 45
            degrees), so a direction its events determine `r` times worse than the best
            follows the model through its neighbours once `r` is above about `1 / (34 lambda)`
            (0.6 at the default: the model carries every direction about as much as the
            window's own events). 0 = off. Why 0.05:
            docs/calibration.md#trajectory_stiffness-and-the-turning-prior.
        min_improvement, max_inconsistency: the frame shows measurable motion when the
            median over windows of the relative contrast gain of the solution over zero
            motion exceeds `min_improvement`, or when that gain is positive and the windows
            agree: the median of `|u_i - prediction_i| / |u_i|` (prediction from the
            neighbours, as in the consistency pass) is below `max_inconsistency`. Otherwise
            the kernel is a delta and `motion` is False (thresholds between moving and still
            scenes: docs/calibration.md#min_improvement-and-max_inconsistency-motion-detection).
        trajectory: the route from the windows to the kernel (static): `"paper"` (the refit
            displacements, velocities at the window centres, the quadratic fit and eq. 5) or
            `"joint"` (that route's trajectory as the start of one cubic B-spline over the
            exposure fitted to all its events by contrast maximisation, `_joint.py`; the kernel
            is that spline's where the fit clearly beats its start, else the paper route's;
            docs/algorithms.md, section 4).
        motion_model: the warp of each window (`_motion.AbstractMotionModel`; default
            `Translation()`, the paper's eq. 1) (static: it sets the parameter count).
        pixel_lag: the photoreceptor's lag in the event times (`_lag.py`, host side, static):
            `"off"` (the times as recorded) or `"correct"` (every event of a pixel's run of
            events takes the run's first event's time, less `_lag.RUN_SHIFT`: for band-limited
            pixels, whose late events of a run lag the edge that fired them; it harms an ideal
            pixel's events); docs/algorithms.md#pixel-lag.
        field_grid: `(gx, gy)` regions the kernel field of a spatially varying model
            (`Rotation`, `Affine`; `KernelEstimate.field`) starts from; an axis is refined while
            neighbouring kernels differ by more than `_estimate.MAX_NEIGHBOUR_SHIFT` (host
            side, static).
    """

    n_windows: int = eqx.field(static=True, default=8)
    window_length: Float[Array, ""] = eqx.field(default=1.25, converter=_f32)
    max_events: int | None = eqx.field(static=True, default=None)
    round_down: bool = eqx.field(static=True, default=True)
    seed: int = eqx.field(static=True, default=0)
    image: str = eqx.field(static=True, default="polarity")
    objective: str = eqx.field(static=True, default="variance")
    solver: str = eqx.field(static=True, default="bfgs")
    sigma: Float[Array, ""] = eqx.field(default=1.0, converter=_f32)
    smoothing_radius: int = eqx.field(static=True, default=3)
    fov_taper: float = eqx.field(static=True, default=8.0)
    jitter: bool = eqx.field(static=True, default=True)
    max_displacement: float = eqx.field(static=True, default=24.0)
    grid_scale: int = eqx.field(static=True, default=4)
    grid_step: float = eqx.field(static=True, default=2.0)
    grid_events: int = eqx.field(static=True, default=4096)
    init: str = eqx.field(static=True, default="correlation")
    solve_scale: int = eqx.field(static=True, default=2)
    refine_steps: int = eqx.field(static=True, default=6)
    coarse_events: int = eqx.field(static=True, default=8192)
    grid_sigma: Float[Array, ""] = eqx.field(default=4.0, converter=_f32)
    grid_smoothing_radius: int = eqx.field(static=True, default=3)
    max_steps: int = eqx.field(static=True, default=16)
    rtol: float = eqx.field(static=True, default=1e-4)
    atol: float = eqx.field(static=True, default=1e-2)
    consistency: bool = eqx.field(static=True, default=True)
    midpoint_correction: bool = eqx.field(static=True, default=True)
    taper: str = eqx.field(static=True, default="hann")
    max_resolve: int = eqx.field(static=True, default=2)
    window_batch: int | None = eqx.field(static=True, default=None)
    trajectory_stiffness: Float[Array, ""] = eqx.field(default=0.05, converter=_f32)
    consistency_tolerance: Float[Array, ""] = eqx.field(default=1.0, converter=_f32)
    consistency_relative: Float[Array, ""] = eqx.field(default=0.25, converter=_f32)
    min_events: Float[Array, ""] = eqx.field(default=64.0, converter=_f32)
    min_improvement: Float[Array, ""] = eqx.field(default=0.05, converter=_f32)
    max_inconsistency: Float[Array, ""] = eqx.field(default=0.4, converter=_f32)
    motion_model: AbstractMotionModel = eqx.field(static=True, default=Translation())
    trajectory: str = eqx.field(static=True, default="paper")
    field_grid: tuple[int, int] = eqx.field(static=True, default=(6, 4))
    pixel_lag: str = eqx.field(static=True, default="off")

    def __check_init__(self):
        if self.n_windows < 1:
            raise ValueError(f"n_windows must be at least 1, got {self.n_windows}")
        if self.window_batch is not None and self.window_batch < 1:
            raise ValueError(f"window_batch must be at least 1 or None, got {self.window_batch}")
        if self.image not in IMAGES:
            raise ValueError(f"image must be one of {IMAGES}, got {self.image!r}")
        if self.objective not in _contrast.OBJECTIVES:
            raise ValueError(
                f"objective must be one of {_contrast.OBJECTIVES}, got {self.objective!r}"
            )
        if self.taper not in TAPERS:
            raise ValueError(f"taper must be one of {TAPERS}, got {self.taper!r}")
        if self.init not in INITS:
            raise ValueError(f"init must be one of {INITS}, got {self.init!r}")
        if self.trajectory not in TRAJECTORIES:
            raise ValueError(f"trajectory must be one of {TRAJECTORIES}, got {self.trajectory!r}")
        if self.pixel_lag not in LAG_MODES:
            raise ValueError(f"pixel_lag must be one of {LAG_MODES}, got {self.pixel_lag!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        if self.grid_scale < 1 or self.grid_step <= 0 or self.max_displacement <= 0:
            raise ValueError("grid_scale, grid_step and max_displacement must be positive")
        if not isinstance(self.motion_model, AbstractMotionModel):
            raise ValueError(
                f"motion_model must be an AbstractMotionModel, got {type(self.motion_model).__name__}"
            )
        if len(self.field_grid) != 2 or min(self.field_grid) < 1:
            raise ValueError(f"field_grid must be (gx, gy) >= 1, got {self.field_grid!r}")
        if self.max_events is not None and self.max_events < 1:
            raise ValueError(f"max_events must be None or at least 1, got {self.max_events}")


#: Static fields of `KernelConfig` that only the host-side stages read (window slicing, the
#: refit, the joint route, the kernel field): the jitted per-window core never sees them.
HOST_ONLY_FIELDS = ("max_events", "round_down", "midpoint_correction", "trajectory", "field_grid",
                    "pixel_lag")
_HOST_DEFAULTS = {name: KernelConfig.__dataclass_fields__[name].default for name in HOST_ONLY_FIELDS}


def core_config(config: KernelConfig) -> KernelConfig:
    """`config` with its `HOST_ONLY_FIELDS` at their defaults: what the jitted per-window core
    is called with, so that configs differing only on the host side (the joint route against
    the paper route, another field grid) share one compiled program."""
    return dataclasses.replace(config, **_HOST_DEFAULTS)
