"""Blur kernel estimation from events: per-window contrast maximisation, vmapped and jitted.

Paper sections 3.1.1 to 3.1.3. For one frame:

1. host: slice the exposure into `N` windows (length `T = window_length * D`, overlapping when
   above 1), pad them to a bucket length (`_windows.py`);
2. jitted core (`estimate_windows`, pure, composable with `jit`, `vmap`, `grad`):
   a. seeded sub-pixel jitter of the integer event coordinates (ALGORITHMS.md section 2:
      without it the variance has a cusp at zero displacement along either axis), and a time
      taper of the votes (Hann by default: long windows, centre-weighted);
   b. per window, a robust start: the FFT cross-correlation of the window's two halves on a
      coarse canvas scores every displacement `u = v T` px on the grid at once (from zero a
      local solver lands in the wrong basin); `init="grid"` evaluates the contrast on a grid;
   c. per window, `optx.minimise` (BFGS by default) of the negative contrast: on a 1/2
      resolution canvas with an evenly spread subset of the events, then a short refinement at full
      resolution with all of them. The loss is divided by a curvature probe at the start so
      that the solver's unit initial Hessian is about right (steps and tolerances in px);
   d. a consistency pass: the windows furthest from what their neighbours predict (a cubic
      through the two on each side) are re-solved from that prediction, and the re-solve is
      kept only where it reaches a better contrast;
   e. per-window result codes; windows with too few events, or whose solve failed, are filled
      by linear interpolation from the good ones; each window's 2x2 curvature at its solution;
   Every loss weights the warped events down near the sensor border (`fov_taper`): the field
   of view's edge does not move with the content and would pull weakly constrained components
   towards zero motion.
3. host: the displacements refitted with the curvatures as weights and a turning-motion
   penalty (`curvature_weighted_fit`: a direction a window barely determines, the aperture
   problem on anisotropic texture, follows its neighbours along a path that may turn at a
   fitted rate; windows the model cannot follow are down-weighted), velocities `u / T`
   corrected to the window centres (`point_velocities`), the quadratic fit and integration
   of eq. 5 (`_trajectory.py`), the dense position curve and the kernel (`_kernel.py`); a
   delta kernel when the windows show no measurable motion.

All `N` windows go through one `vmap`; `optx.minimise` runs with `throw=False` so one bad
window never aborts the frame. The compiled entry point is `estimate_windows_jit` (it passes
`_contrast.COMPILER_OPTIONS`).
"""

import dataclasses
import functools
import math
import time
import typing
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import optimistix as optx
import scipy.linalg

from . import _contrast
from ._custom_types import Array, Float, Int, float32_scalar
from ._errors import InputError
from ._events import Events
from ._kernel import rasterise_kernel
from ._trajectory import (
    TAPERS,
    dense_trajectory,
    interval_displacements,
    point_velocities,
    samples_for,
    taper_weights,
)
from ._windows import WindowInfo, Windows, make_windows

SOLVERS = ("bfgs", "nonlinear_cg", "least_squares")
IMAGES = ("polarity", "count")
INITS = ("correlation", "grid")


class WindowResult(eqx.Enumeration):
    """Outcome of one window's solve."""

    successful = "successful"
    max_steps_reached = "the solver ran out of steps; the best point found is kept"
    re_solved = "far from its neighbours; re-solved from their interpolation (better contrast)"
    too_few_events = "too few events; displacement interpolated from the neighbouring windows"
    solver_failed = "the solver failed; displacement interpolated from the neighbouring windows"
    nonfinite = "non-finite objective; displacement interpolated from the neighbouring windows"


# Codes whose displacement is the window's own solve (the others are interpolated).
_OWN = ("successful", "max_steps_reached", "re_solved")


_f32 = float32_scalar


@typing.final
class KernelConfig(eqx.Module):
    """Settings of the kernel estimator (a final module: do not subclass).

    Shape-setting and discrete fields are static (a change recompiles); continuous ones are
    float32 arrays (they can be swept under `vmap` or differentiated without recompiling).

    Attributes:
        n_windows: `N`, number of windows per exposure (static).
        window_length: `T / D` (1 = windows tile the exposure; > 1 overlap). The default,
            1.25 with the Hann taper, was the most accurate of 1 to 2 on simulated circles,
            waves, spirals and lines (longer windows average sub-pixel artefacts better but
            bend more on turning paths).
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
            content and pulls weakly constrained components towards zero); 0 = off (static).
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
            accepted step moves less than about `atol` (float32 rounding of the contrast sum
            makes the objective noisy below about 0.01 px, where a tighter tolerance only
            spends steps backtracking).
        consistency: run the consistency pass (static).
        taper: time weighting of the events in a window, `"none"`, `"triangle"` or `"hann"`
            (static); with `window_length` above 1 it keeps windows long (more events, more of
            the motion) while weighting the centre.
        midpoint_correction: turn each window's linear-warp estimate into the velocity at its
            centre before the quadratic fit (`_trajectory.point_velocities`) (static).
        max_resolve: most windows re-solved by the consistency pass (static; the furthest
            from their neighbours' prediction first).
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
            window's own events). 0 = off. Chosen on simulated circles, waves, spirals, lines
            and random sums of sinusoids (hand-shake-like, 5 to 20 Hz; table1_estimator.md
            section 5): 0.05 (of 0.01, 0.02, 0.05, 0.1) against the fourth-difference
            penalty at 0.002 it replaces lifted the Table 1 spirals by 0.8 dB and the shake
            paths by 1.2 dB on average (1.0 and 2.0 dB with the robust passes), and lowered
            no pattern's mean.
        min_improvement, max_inconsistency: the frame shows measurable motion when the
            median over windows of the relative contrast gain of the solution over zero
            motion exceeds `min_improvement`, or when that gain is positive and the windows
            agree: the median of `|u_i - prediction_i| / |u_i|` (prediction from the
            neighbours, as in the consistency pass) is below `max_inconsistency`. Otherwise
            the kernel is a delta and `motion` is False. Measured: gains 0.01 to 0.27 and
            inconsistency 0.1 to 0.2 on simulated motion (0.6 at 32 windows of 1.5k events);
            gains up to 0.044 and inconsistency 0.7 to 2.5 on the still DAVIS346 recording and
            a still simulated scene.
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
    trajectory_stiffness: Float[Array, ""] = eqx.field(default=0.05, converter=_f32)
    consistency_tolerance: Float[Array, ""] = eqx.field(default=1.0, converter=_f32)
    consistency_relative: Float[Array, ""] = eqx.field(default=0.25, converter=_f32)
    min_events: Float[Array, ""] = eqx.field(default=64.0, converter=_f32)
    min_improvement: Float[Array, ""] = eqx.field(default=0.05, converter=_f32)
    max_inconsistency: Float[Array, ""] = eqx.field(default=0.4, converter=_f32)

    def __check_init__(self):
        if self.n_windows < 1:
            raise ValueError(f"n_windows must be at least 1, got {self.n_windows}")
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
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        if self.grid_scale < 1 or self.grid_step <= 0 or self.max_displacement <= 0:
            raise ValueError("grid_scale, grid_step and max_displacement must be positive")
        if self.max_events is not None and self.max_events < 1:
            raise ValueError(f"max_events must be None or at least 1, got {self.max_events}")


class WindowSolution(eqx.Module):
    """What the jitted core returns, per window (arrays only, so it vmaps).

    Attributes:
        displacement: `[N, 2]` displacement of the content over each window, px
            (`v = displacement / T`).
        loss: `[N]` objective at the solution (negative normalised contrast, on the coarse
            solve canvas and a subset of the events: it ranks solutions).
        improvement: `[N]` relative contrast gain of the solution over zero motion.
        result: `[N]` `WindowResult`.
        steps: `[N]` solver steps (both passes).
        curvature: `[N, 2, 2]` Hessian of the loss at the solution, per px^2 (central
            differences of its gradient, 0.5 px, on the coarse solve's canvas and events,
            scaled to the full loss): how well the events determine each direction (on
            anisotropic texture one eigenvalue is 10 to 50 times the other).
    """

    displacement: Float[Array, "n 2"]
    loss: Float[Array, " n"]
    improvement: Float[Array, " n"]
    result: WindowResult
    steps: Int[Array, " n"]
    curvature: Float[Array, "n 2 2"]


def _grid(config: KernelConfig) -> np.ndarray:
    g = int(math.ceil(config.max_displacement / config.grid_step))
    offs = config.grid_step * np.arange(-g, g + 1, dtype=np.float32)
    gx, gy = np.meshgrid(offs, offs, indexing="xy")
    return np.stack([gx.ravel(), gy.ravel()], axis=-1)


def _make_solver(config: KernelConfig):
    if config.solver == "bfgs":
        return optx.BFGS(rtol=config.rtol, atol=config.atol)
    if config.solver == "nonlinear_cg":
        return optx.NonlinearCG(rtol=config.rtol, atol=config.atol)
    return optx.LevenbergMarquardt(rtol=config.rtol, atol=config.atol)


def _solve(loss_fn, u0, args, config: KernelConfig, max_steps: int, kind: str | None = None):
    """One window's local solve; returns arrays only (value, ok flag, steps)."""
    kind = config.solver if kind is None else kind
    config = dataclasses.replace(config, solver=kind)
    solver = _make_solver(config)
    if kind == "least_squares":
        # Least-squares form: the residual is the loss's gradient, so Levenberg-Marquardt is a
        # damped Newton method on the stationarity condition (its Jacobian is the 2x2 Hessian,
        # by reverse mode through the hand-written adjoint, hence jac="bwd"). It converges to
        # the stationary point of the basin it starts in: the start must be good (it is).
        def residual(u, a):
            return jax.grad(loss_fn)(u, a)

        sol = optx.least_squares(
            residual, solver, u0, args, options={"jac": "bwd"}, max_steps=max_steps, throw=False,
        )
    else:
        sol = optx.minimise(loss_fn, solver, u0, args, max_steps=max_steps, throw=False)
    ok = sol.result == optx.RESULTS.successful
    out_of_steps = sol.result == optx.RESULTS.nonlinear_max_steps_reached
    return sol.value, ok, out_of_steps, sol.stats["num_steps"]


def _interpolate(values: Float[Array, "n 2"], good: Float[Array, " n"]) -> Float[Array, "n 2"]:
    """Linear interpolation (in window index) of `values` at the windows where `good` is
    False from the nearest good windows on each side; ends copy the nearest good window.
    All windows bad: zeros."""
    n = values.shape[0]
    idx = jnp.arange(n)
    left = jax.lax.cummax(jnp.where(good, idx, -1))
    right = jax.lax.cummin(jnp.where(good, idx, n), reverse=True)
    has_l = left >= 0
    has_r = right < n
    lv = values[jnp.clip(left, 0, n - 1)]
    rv = values[jnp.clip(right, 0, n - 1)]
    span = jnp.maximum(right - left, 1)
    frac = ((idx - left) / span)[:, None]
    both = lv + frac * (rv - lv)
    out = jnp.where(
        (has_l & has_r)[:, None], both,
        jnp.where(has_l[:, None], lv, jnp.where(has_r[:, None], rv, 0.0)),
    )
    return jnp.where(good[:, None], values, out)


def neighbour_prediction(u: Float[Array, "n 2"]) -> Float[Array, "n 2"]:
    """What the neighbours say window `i` should be, leaving `i` out (velocity is smooth in
    time): the cubic through `i-2, i-1, i+1, i+2` inside, `(-u_{i-2} + 4 u_{i-1} + 4 u_{i+1} -
    u_{i+2}) / 6` (exact for cubic motion, so a turning path is not flagged), the mean of the
    two neighbours next to the ends, and the quadratic extrapolation from the three nearest at
    the ends. Fewer windows fall back to lower orders."""
    xp = np if isinstance(u, np.ndarray) else jnp
    n = u.shape[0]
    if n == 1:
        return u
    if n == 2:
        return u[::-1]
    if n == 3:
        return xp.stack([2 * u[1] - u[2], 0.5 * (u[0] + u[2]), 2 * u[1] - u[0]])
    first = (3 * u[1] - 3 * u[2] + u[3])[None]
    last = (3 * u[-2] - 3 * u[-3] + u[-4])[None]
    if n == 4:
        return xp.concatenate([first, 0.5 * (u[:-2] + u[2:]), last])
    cubic = (-u[:-4] + 4 * u[1:-3] + 4 * u[3:-1] - u[4:]) / 6.0  # windows 2..n-3
    return xp.concatenate(
        [first, 0.5 * (u[0:1] + u[2:3]), cubic, 0.5 * (u[-3:-2] + u[-1:]), last]
    )


def _result_code(out_of_steps, re_solved, converged, finite, enough) -> WindowResult:
    """One window's code from scalar flags (later checks take precedence)."""
    R = WindowResult
    result = R.where(out_of_steps, R.max_steps_reached, R.successful)
    result = R.where(re_solved, R.re_solved, result)
    result = R.where(converged, result, R.solver_failed)
    result = R.where(finite, result, R.nonfinite)
    return R.where(enough, result, R.too_few_events)


def estimate_windows(windows: Windows, config: KernelConfig, key: Array) -> WindowSolution:
    """Per-window displacement by contrast maximisation, all windows in one `vmap`.

    Pure function of arrays: works under the caller's `jax.jit` and `jax.vmap` (e.g. over a
    config whose `sigma` is batched; tested). The objective itself (`_contrast.loss`) is
    differentiable in the displacement and in `sigma` (tested against finite differences); the
    returned `loss` and `improvement` are differentiable in the continuous config fields with
    the solution held fixed. Derivatives of the solved displacements themselves are not
    provided (the implicit-function adjoint would need forward mode through the hand-written
    reverse-mode adjoint). Use `estimate_windows_jit` for the compiled entry point (it passes
    `_contrast.COMPILER_OPTIONS`; pass them to your own `jax.jit` too).

    Arguments:
        windows: padded windows (`make_windows`): `[N, L]` positions px, normalised times,
            polarities (0 = padding), `[N]` counts.
        config: estimator settings.
        key: PRNG key of the sub-pixel jitter.

    Returns:
        A `WindowSolution` (displacement per window in px; divide by `T` for px/s).
    """
    x = jnp.asarray(windows.x, jnp.float32)
    y = jnp.asarray(windows.y, jnp.float32)
    s = jnp.asarray(windows.s, jnp.float32)
    p = jnp.asarray(windows.p, jnp.float32)
    count = jnp.asarray(windows.count)
    n, L = x.shape
    if config.jitter:
        # One key per window and 1-D draws: an event's jitter depends on its window and its
        # place in it, not on the padded length or the number of windows (so a frame gives the
        # same result alone or padded into a batch).
        def jitter(k):
            kx, ky = jr.split(k)
            return (jr.uniform(kx, (L,), jnp.float32, -0.5, 0.5),
                    jr.uniform(ky, (L,), jnp.float32, -0.5, 0.5))

        jx, jy = jax.vmap(jitter)(jr.split(key, n))
        x, y = x + jx, y + jy
    w = p if config.image == "polarity" else jnp.abs(p)
    if config.taper != "none":
        w = w * taper_weights(s, config.taper)

    margin = 0.5 * config.max_displacement
    radius = config.smoothing_radius
    fine_canvas = _contrast.make_canvas(windows.sensor_size, margin=margin + radius)
    coarse_canvas = _contrast.make_canvas(
        windows.sensor_size, margin=margin + radius * config.solve_scale,
        scale=config.solve_scale,
    )
    g_radius = config.grid_smoothing_radius
    g_canvas = _contrast.make_canvas(
        windows.sensor_size, margin=margin + g_radius * config.grid_scale,
        scale=config.grid_scale,
    )
    cands = jnp.asarray(_grid(config))

    def spread(size):
        # `[N, size]` indices of a subset spanning each window's valid events evenly in time
        # (not the first events), or all of them (then padding) when it has at most `size`:
        # it depends on the window's own count, not on the padded length.
        size = min(size, L)
        j = jnp.arange(size, dtype=jnp.float32)
        c = count[:, None].astype(jnp.float32)
        spaced = jnp.floor(j * (c / size)).astype(jnp.int32)
        return jnp.where(c > size, spaced, j.astype(jnp.int32))

    g_idx, c_idx = spread(config.grid_events), spread(config.coarse_events)

    def scaled_loss(canvas):
        def fn(u, a):
            xa, ya, sa, wa, sigma, scale = a
            return _contrast.loss(
                u, xa, ya, sa, wa, sigma, canvas, radius=radius, objective=config.objective,
                fov_taper=config.fov_taper,
            ) / scale

        return fn

    coarse_loss = scaled_loss(coarse_canvas)
    fine_loss = scaled_loss(fine_canvas)

    def grid_loss(u, xa, ya, sa, wa):
        return _contrast.loss(
            u, xa, ya, sa, wa, config.grid_sigma, g_canvas, radius=g_radius,
            objective=config.objective,
        )

    def subset(xw, yw, sw, ww, idx):
        # A subset spanning the window (`spread`) is enough for a start, a scale, comparisons.
        return xw[idx], yw[idx], sw[idx], ww[idx]

    def coarse_subset(xw, yw, sw, ww, ci):
        """The coarse solve's subset and its weight fraction `f`: the subset's loss varies
        about `f` times as much as the full one's (see `curvature_scale`)."""
        xc, yc, sc, wc = subset(xw, yw, sw, ww, ci)
        return (xc, yc, sc, wc), jnp.sum(wc * wc) / jnp.maximum(jnp.sum(ww * ww), 1e-12)

    def quick_loss(u, xw, yw, sw, ww, gi):
        """Unscaled loss on the coarse canvas and the subset: cheap, for comparisons."""
        return coarse_loss(u, (*subset(xw, yw, sw, ww, gi), config.sigma, 1.0))

    def initialise(xw, yw, sw, ww, gi):
        # (b) Robust start.
        xg, yg, sg, wg = subset(xw, yw, sw, ww, gi)
        if config.init == "correlation":
            u0, _ = _contrast.half_window_correlation(
                xg, yg, sg, wg, config.grid_sigma, g_canvas, radius=g_radius,
                max_displacement=config.max_displacement,
            )
            return u0
        losses = jax.lax.map(lambda u: grid_loss(u, xg, yg, sg, wg), cands, batch_size=64)
        return cands[jnp.argmin(losses)]

    def curvature_scale(u0, xw, yw, sw, ww, gi):
        # (c) Divide the loss by its curvature at the start so that the solver's unit initial
        # Hessian is about right (quasi-Newton steps in px from the first one).
        h = 1.0
        probes = u0 + jnp.array([[0, 0], [h, 0], [-h, 0], [0, h], [0, -h]], jnp.float32)
        pv = jax.vmap(lambda u: quick_loss(u, xw, yw, sw, ww, gi))(probes)
        curv = 0.5 * (pv[1] + pv[2] + pv[3] + pv[4] - 4 * pv[0]) / h**2
        curv = jnp.maximum(jnp.abs(curv), 1e-3 * jnp.abs(pv[0]) + 1e-12)
        # The probe ran on a subset holding a fraction f of the weight: its u-dependent part
        # (event pairs, ~f^2, over the normalisation, ~f) is f times the full loss's.
        _, _, _, wg = subset(xw, yw, sw, ww, gi)
        return curv * jnp.sum(ww * ww) / jnp.maximum(jnp.sum(wg * wg), 1e-12)

    def local_solve(u0, xw, yw, sw, ww, ci, scale):
        """Coarse solve (coarse canvas, a `spread` subset of `coarse_events` per window), then a
        short full-resolution refinement with every event (`refine_steps`)."""
        args = (xw, yw, sw, ww, config.sigma, scale)
        u, ok, oos, steps = u0, jnp.array(True), jnp.array(False), jnp.array(0)
        if config.solve_scale > 1:
            events, f = coarse_subset(xw, yw, sw, ww, ci)
            c_args = (*events, config.sigma, scale * f)
            # The least-squares form is a Newton method: it needs a start inside the peak's
            # concave region, so the coarse stage stays BFGS and it polishes (refinement).
            kind = "bfgs" if config.solver == "least_squares" else config.solver
            u, ok, oos, steps = _solve(coarse_loss, u, c_args, config, config.max_steps, kind)
        if config.solve_scale == 1 or config.refine_steps > 0:
            n_fine = config.max_steps if config.solve_scale == 1 else config.refine_steps
            u, ok2, oos2, steps2 = _solve(fine_loss, u, args, config, n_fine)
            if config.solve_scale > 1:
                # Running out of refinement steps is expected (the start is already close).
                ok, oos = ok & (ok2 | oos2), oos
            else:
                ok, oos = ok2, oos2
            steps = steps + steps2
        return u, ok, oos, steps

    def solve_and_rank(u0, xw, yw, sw, ww, gi, ci, sc):
        """A re-solve from `u0` and its `quick_loss` (to rank it against the first solve)."""
        u2, ok2, oos2, st2 = local_solve(u0, xw, yw, sw, ww, ci, sc)
        return u2, ok2, oos2, st2, quick_loss(jax.lax.stop_gradient(u2), xw, yw, sw, ww, gi)

    def one_window(xw, yw, sw, ww, gi, ci):
        u0 = jax.lax.stop_gradient(initialise(xw, yw, sw, ww, gi))
        scale = jax.lax.stop_gradient(curvature_scale(u0, xw, yw, sw, ww, gi))
        u, ok, out_of_steps, steps = local_solve(u0, xw, yw, sw, ww, ci, scale)
        # Motion evidence: relative contrast gain of the solution over zero motion.
        at_zero = quick_loss(jnp.zeros(2, jnp.float32), xw, yw, sw, ww, gi)
        f = quick_loss(jax.lax.stop_gradient(u), xw, yw, sw, ww, gi)
        improvement = f / jnp.minimum(at_zero, -1e-12) - 1.0
        return u, ok, out_of_steps, steps, improvement, scale, f

    u, ok, out_of_steps, steps, improvement, scale, f = jax.vmap(one_window)(
        x, y, s, w, g_idx, c_idx
    )

    finite = jnp.isfinite(f) & jnp.all(jnp.isfinite(u), axis=-1)
    enough = count >= config.min_events
    own = enough & finite & (ok | out_of_steps)
    re_solved = jnp.zeros(n, bool)

    if config.consistency and n >= 3:
        # (d) Consistency: re-solve windows far from what their (good) neighbours predict,
        # from that prediction; keep the re-solve where it reaches a better contrast.
        filled = _interpolate(u, own)
        pred = neighbour_prediction(filled)
        dist = jnp.linalg.norm(u - pred, axis=-1)
        tol = config.consistency_tolerance + config.consistency_relative * jnp.linalg.norm(
            pred, axis=-1
        )
        flag = enough & ((dist > tol) | ~own)

        # Re-solve at most `max_resolve` windows (the furthest flagged ones): a vmapped solve
        # costs the same for every window in the batch, so only those are gathered.
        k = min(config.max_resolve, n)
        score = jnp.where(flag, dist / tol, -1.0)
        _, pick = jax.lax.top_k(score, k)
        picked = flag[pick]

        def resolve(_):
            out = jax.vmap(solve_and_rank)(
                jax.lax.stop_gradient(pred[pick]), x[pick], y[pick], s[pick], w[pick],
                g_idx[pick], c_idx[pick], scale[pick],
            )
            u2, ok2, oos2, st2, f2 = out
            # Back to all windows; windows not picked keep their first solve.
            return (u.at[pick].set(u2), ok.at[pick].set(ok2), out_of_steps.at[pick].set(oos2),
                    jnp.zeros_like(steps).at[pick].set(st2), f.at[pick].set(f2))

        def keep(_):
            return u, ok, out_of_steps, jnp.zeros_like(steps), f

        u2, ok2, oos2, steps2, f2 = jax.lax.cond(jnp.any(flag), resolve, keep, None)
        flag = jnp.zeros(n, bool).at[pick].set(picked)
        finite2 = jnp.isfinite(f2) & jnp.all(jnp.isfinite(u2), axis=-1)
        better = flag & finite2 & (ok2 | oos2) & ((f2 < f) | ~own)
        u = jnp.where(better[:, None], u2, u)
        f = jnp.where(better, f2, f)
        ok = jnp.where(better, ok2, ok)
        out_of_steps = jnp.where(better, oos2, out_of_steps)
        steps = steps + jnp.where(flag, steps2, 0)
        finite = jnp.where(better, finite2, finite)
        own = own | better
        re_solved = better

    def hessian(uw, xw, yw, sw, ww, ci):
        # On the coarse solve's canvas and subset (an eighth of the cost of the full loss at
        # 65k events per window; the fit only needs the directions and their ratio), divided
        # by the subset's weight fraction to approximate the full loss's curvature.
        h = 0.5
        events, f = coarse_subset(xw, yw, sw, ww, ci)
        args = (*events, config.sigma, 1.0)
        g = jax.grad(coarse_loss)
        cols = [(g(uw + h * e, args) - g(uw - h * e, args)) / (2 * h) for e in jnp.eye(2)]
        hm = jnp.stack(cols, axis=1) / jnp.maximum(f, 1e-12)
        return 0.5 * (hm + hm.T)

    curvature = jax.vmap(hessian)(jax.lax.stop_gradient(u), x, y, s, w, c_idx)

    # (e) Result codes; fill the windows without a usable solve of their own.
    result = jax.vmap(_result_code)(out_of_steps, re_solved, ok | out_of_steps, finite, enough)
    u = _interpolate(jnp.where(own[:, None], u, 0.0), own)
    f = jnp.where(own, f, jnp.nan)
    return WindowSolution(
        displacement=u, loss=f, improvement=improvement, result=result, steps=steps,
        curvature=curvature,
    )


estimate_windows_jit = eqx.filter_jit(estimate_windows, compiler_options=_contrast.COMPILER_OPTIONS)


# --------------------------------------------------------------------------------------------
# Host API.


class Trajectory(typing.NamedTuple):
    """Dense displacement curve: `times` `[M]` s (absolute, float64) and `displacements`
    `[M, 2]` px of the content relative to mid-exposure."""

    times: np.ndarray
    displacements: np.ndarray


@dataclasses.dataclass(frozen=True)
class KernelEstimate:
    """Result of `estimate_kernel` for one exposure (host-side numpy arrays).

    Attributes:
        kernel: `[k, k]` float32 PSF (CONTRACT conventions), a delta when `motion` is False.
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
        timings: seconds per stage (`windows`, `solve` (includes any compile), `kernel`).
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

    @property
    def messages(self) -> tuple[str, ...]:
        """Human-readable meaning of each window's result code."""
        return tuple(WindowResult[getattr(WindowResult, n)] for n in self.result_names)

    def to_report(self) -> dict[str, Any]:
        """A JSON-able summary (lists and floats only)."""

        def fl(a):
            return [None if not np.isfinite(v) else float(v) for v in np.ravel(a)]

        return {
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


#: Turn per window spacing the refit's motion model considers, degrees (grid of the profile).
TURN_GRID_DEG = np.linspace(0.0, 90.0, 21)


def turning_differences(n: int, cos_turn: float) -> np.ndarray:
    """`[n - 4, n]` filter `(1 - 2 c L + L^2)^2` along a window sequence (`c = cos_turn`, `L`
    the shift by one window): zero on `(a + b i) cos(theta i) + (c + d i) sin(theta i)` for the
    turn `theta = arccos c` per window (circles, spirals with a linearly growing radius, one
    sinusoid per axis); at `c = 1` the fourth difference (zero on cubics)."""
    c = float(cos_turn)
    taps = np.array([1.0, -4 * c, 4 * c * c + 2, -4 * c, 1.0])
    rows = np.zeros((n - 4, n))
    for r in range(n - 4):
        rows[r, r : r + 5] = taps
    return rows


@functools.lru_cache(maxsize=16)
def _turning_grams(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The refit's candidate turns for `n` windows: `[G]` cosines (`TURN_GRID_DEG`; one, no
    turn, for `n = 4`, where third differences stand in) and `[G, n, n]` per-axis penalty
    Gram matrices `F' F` (read-only: cached per `n`, every frame of a config shares them)."""
    if n == 4:
        grid, rows = np.ones(1), np.diff(np.eye(n), 3, axis=0)[None]
    else:
        grid = np.cos(np.radians(TURN_GRID_DEG))
        rows = np.stack([turning_differences(n, c) for c in grid])
    grams = np.einsum("gri,grj->gij", rows, rows)
    grid.flags.writeable = grams.flags.writeable = False
    return grid, grams


#: Reweighting passes of the refit, the Cauchy scale in median residuals, and the residual
#: (px along a window's best-determined direction) below which nothing counts as an outlier:
#: about the per-window noise of the contrast maximum on simulated scenes.
ROBUST_PASSES, OUTLIER_SCALE, RESIDUAL_FLOOR = 2, 3.0, 0.05
#: A window whose curvature has an eigenvalue below `-SADDLE_RATIO` times its largest is not at
#: a maximum and gets no weight (measured: -0.002 on flat directions of brick that are
#: noise, -0.41 on a solve that failed).
SADDLE_RATIO = 0.05


def curvature_weighted_fit(
    u: np.ndarray, curvature: np.ndarray, own: np.ndarray, stiffness: float
) -> tuple[np.ndarray, np.ndarray]:
    """Window displacements `[N, 2]` px refitted with each window's `[N, 2, 2]` curvature as
    its weight and a turning-motion penalty (see `KernelConfig.trajectory_stiffness`); windows
    not in `own`, or whose curvature is not a maximum (`SADDLE_RATIO`), get weight 0 (the
    penalty fills them).

    Minimises `J = sum_i t_i (u_i - e_i)' W_i (u_i - e_i) + stiffness sum_k |F(c_k) u_k|^2`
    over the displacements and, per axis `k`, the cosine `c_k` of the turn per window
    (`turning_differences`; the profile of `J` over `TURN_GRID_DEG`, two rounds of one axis at
    a time). A polynomial penalty is biased on turning paths (the fourth differences of a
    circle sampled every 45 degrees are a third of its amplitude); this one is zero on them
    and is the fourth difference for straight and gently curved motion. The trust `t_i` starts
    at 1 and is reweighted `ROBUST_PASSES` times by a Cauchy weight of the window's residual
    `|u_i - e_i|_W` (scale `OUTLIER_SCALE` median residuals, at least `RESIDUAL_FLOOR` px): a
    window whose estimate the motion model cannot follow (a velocity that reverses inside
    it, a wrong basin) loses its say instead of bending its neighbours.

    Returns:
        `(u, cos_turn)`: the refitted `[N, 2]` displacements and the `[2]` cosines (1 = no
        turn). `u` unchanged and cosines 1 for `N < 4`, `stiffness <= 0`, or fewer than 4
        windows with a usable curvature (the penalty's null space, four motions per axis,
        needs 4); `N = 4` uses third differences (exact for quadratic motion).
    """
    n = len(u)
    flat = np.ones(2)
    if n < 4 or stiffness <= 0:
        return u, flat
    blocks = np.zeros((n, 2, 2))  # W_i, 0 for windows without a usable curvature
    for i in np.flatnonzero(own & np.all(np.isfinite(curvature), axis=(1, 2))):
        vals, vecs = np.linalg.eigh(np.asarray(curvature[i], np.float64))
        top = vals.max()
        if top <= 0 or vals.min() < -SADDLE_RATIO * top:
            # Not a maximum: the solve stopped on a saddle or a slope (a failed window).
            continue
        # A tiny (or slightly negative: flat within noise) eigenvalue: a direction the window
        # does not determine.
        vals = np.clip(vals, 1e-3 * top, top) / top
        blocks[i] = (vecs * vals) @ vecs.T
    weighted = np.any(blocks != 0, axis=(1, 2))
    if weighted.sum() < 4:
        return u, flat
    e = np.asarray(u, np.float64).ravel()
    grid, grams = _turning_grams(n)

    def solve(weight, pick):  # pick: [C, 2] grid indices -> objective [C], displacements [C, 2n]
        pen = np.zeros((len(pick), 2 * n, 2 * n))
        pen[:, 0::2, 0::2] = grams[pick[:, 0]]
        pen[:, 1::2, 1::2] = grams[pick[:, 1]]
        system = weight + stiffness * pen + 1e-9 * np.eye(2 * n)
        rhs = np.broadcast_to(weight @ e, (len(pick), 2 * n))
        x = np.linalg.solve(system, rhs[..., None])[..., 0]
        r = x - e
        cost = np.einsum("ci,ij,cj->c", r, weight, r) + stiffness * np.einsum(
            "ci,cij,cj->c", x, pen, x)
        return cost, x

    def fit(trust):
        weight = scipy.linalg.block_diag(*(trust[:, None, None] * blocks))
        pick = np.zeros(2, int)  # the grid's first candidate: no turn
        if len(grid) > 1:
            for _ in range(2):
                for k in range(2):
                    cands = np.repeat(pick[None], len(grid), axis=0)
                    cands[:, k] = np.arange(len(grid))
                    pick[k] = np.argmin(solve(weight, cands)[0])
        return solve(weight, pick[None])[1][0].reshape(n, 2), grid[pick]

    trust = np.ones(n)
    x, cos_turn = fit(trust)
    for _ in range(ROBUST_PASSES):
        d = x - e.reshape(n, 2)
        residual = np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", d, blocks, d), 0.0))
        scale = max(OUTLIER_SCALE * float(np.median(residual[weighted])), RESIDUAL_FLOOR)
        trust = 1.0 / (1.0 + (residual / scale) ** 2)
        x, cos_turn = fit(trust)
    return x, cos_turn


def kernel_centre(kernel: np.ndarray) -> np.ndarray:
    """Centre of mass `(dx, dy)` px of a kernel relative to its centre pixel."""
    k = np.asarray(kernel, np.float64)
    c = k.shape[0] // 2
    r, q = np.mgrid[: k.shape[0], : k.shape[1]]
    m = k.sum()
    return np.array([(k * q).sum() / m - c, (k * r).sum() / m - c])


def _result_names(codes: np.ndarray) -> tuple[str, ...]:
    names = list(WindowResult._name_to_item.keys())
    by_value = {int(WindowResult._name_to_item[nm]._value): nm for nm in names}
    return tuple(by_value[int(c)] for c in np.ravel(codes))


def estimate_kernel(
    events: Events, t_begin: float, t_end: float, *, config: KernelConfig = KernelConfig()
) -> KernelEstimate:
    """Estimate the blur kernel of the exposure `[t_begin, t_end]` (s) from `events`.

    Arguments:
        events: the event packet (`t` in s). It may extend beyond the exposure.
        t_begin, t_end: exposure, s (float64 host times).
        config: estimator settings.

    Returns:
        A `KernelEstimate`. Windows with too few events are interpolated from their
        neighbours (see `result`); a still scene gives `motion=False` and a delta kernel.

    Raises:
        InputError: `t_end <= t_begin`, an exposure outside the events' time range, or no
            events inside the exposure.
    """
    windows, info, t_begin, t_end, timings = _prepare(events, t_begin, t_end, config)
    t1 = time.perf_counter()
    sol = estimate_windows_jit(windows, config, frame_key(config))
    sol = jax.block_until_ready(sol)
    t2 = time.perf_counter()
    timings["solve"] = t2 - t1
    return _finish(sol, info, windows, config, t_begin, t_end, timings)


def frame_key(config: KernelConfig) -> Array:
    """PRNG key of a frame's sub-pixel jitter (every frame uses the same: `config.seed`)."""
    return jr.PRNGKey(config.seed)


def _prepare(
    events: Events, t_begin: float, t_end: float, config: KernelConfig
) -> tuple[Windows, WindowInfo, float, float, dict[str, float]]:
    """Host step of `estimate_kernel`: validate the exposure and build its padded windows.

    Returns `(windows, info, t_begin, t_end, timings)` with the times as floats (s) and
    `timings["windows"]` set. Raises the `InputError`s `estimate_kernel` documents.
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
    timings = {}
    t0 = time.perf_counter()
    windows, info = make_windows(
        events, t_begin, t_end, n_windows=config.n_windows,
        window_length=float(config.window_length), max_events=config.max_events,
        seed=config.seed, round_down=config.round_down,
    )
    inside = np.searchsorted(events.t, [t_begin, t_end])
    if inside[1] - inside[0] == 0:
        raise InputError(f"no events inside the exposure [{t_begin}, {t_end}] s")
    timings["windows"] = time.perf_counter() - t0
    return windows, info, t_begin, t_end, timings


def _finish(
    sol: WindowSolution, info: WindowInfo, windows: Windows, config: KernelConfig,
    t_begin: float, t_end: float, timings: dict[str, float],
) -> KernelEstimate:
    t2 = time.perf_counter()
    u = np.asarray(sol.displacement, np.float64)
    codes = np.asarray(sol.result._value)
    names = _result_names(codes)
    improvement = np.asarray(sol.improvement, np.float64)
    own = np.array([nm in _OWN for nm in names])
    # Motion needs evidence from the windows together: noise alone (a still camera, flicker)
    # lets windows fit warps that gain a little contrast, but they gain little and disagree
    # with each other. Either a clear median gain, or windows that agree (each close to what
    # its neighbours predict), counts as motion.
    gain = float(np.median(improvement[own])) if own.any() else 0.0
    inconsistency = float("inf")
    if own.sum() >= 3 and len(u) >= 3:
        idx = np.arange(len(u))
        filled = np.stack([np.interp(idx, idx[own], u[own, k]) for k in range(2)], axis=-1)
        pred = neighbour_prediction(filled)
        ratio = np.linalg.norm(filled - pred, axis=1) / np.maximum(
            np.linalg.norm(filled, axis=1), 1e-6
        )
        inconsistency = float(np.median(ratio[own]))
    motion = gain > float(config.min_improvement) or (
        gain > 0.0 and inconsistency < float(config.max_inconsistency)
    )
    curvature = np.asarray(sol.curvature, np.float64)
    u, cos_turn = curvature_weighted_fit(u, curvature, own, float(config.trajectory_stiffness))
    window_velocities = u / info.length
    v = window_velocities
    if config.midpoint_correction:
        v = point_velocities(v, float(info.length / info.spacing), taper=config.taper,
                             cos_turn=cos_turn)
    if not motion:
        v = np.zeros_like(v)
    S = samples_for(v, info.spacing)
    # numpy inputs: the trajectory functions run in numpy (float64, no dispatch cost).
    times, disp = dense_trajectory(v, float(info.spacing), samples_per_interval=S)
    disp = np.asarray(disp, np.float64)
    kernel = rasterise_kernel(disp)
    d = interval_displacements(v, float(info.spacing))
    timings["kernel"] = time.perf_counter() - t2
    return KernelEstimate(
        kernel=kernel,
        velocities=v,
        window_velocities=window_velocities,
        window_times=info.times,
        window_length=float(info.length),
        trajectory=Trajectory(times=t_begin + np.asarray(times, np.float64), displacements=disp),
        displacements=d,
        result=codes,
        result_names=names,
        objective=np.asarray(sol.loss, np.float64),
        improvement=improvement,
        event_counts=np.asarray(info.available),
        events_used=np.asarray(windows.count),
        steps=np.asarray(sol.steps),
        curvature=curvature,
        turn_deg=np.degrees(np.arccos(np.clip(cos_turn, -1.0, 1.0))),
        motion=motion,
        motion_evidence={"median_gain": gain, "inconsistency": inconsistency},
        t_begin=t_begin,
        t_end=t_end,
        timings=timings,
    )
