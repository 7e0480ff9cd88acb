"""The jitted per-window core: contrast maximisation of every window of one exposure.

`estimate_windows(windows, config, key)` is a pure function of arrays (it composes with the
caller's `jit`, `vmap` and `grad`). For the `N` padded windows of an exposure:

1. `jitter_coordinates`: seeded sub-pixel jitter of the integer event coordinates (without it
   the variance has a cusp at zero motion along either axis; docs/algorithms.md), and
   `event_weights`: the votes, tapered in time (Hann by default: long windows, centre-weighted);
2. `solve_window` per window, vmapped over passes of `window_batch` windows: a robust start
   (`initial_params`: the FFT cross-correlation of the window's two halves scores every
   displacement on a coarse canvas at once, or `init="grid"`: the contrast on a grid; from zero
   a local solver lands in the wrong basin), the loss divided by its curvature at the start
   (`curvature_scale`: the solver's unit initial Hessian is then about right, steps and
   tolerances in px), then `local_solve`: a solve on a 1/2 resolution canvas with an evenly
   spread subset of the events and a short refinement at full resolution with all of them;
3. the consistency pass: the windows furthest from what their neighbours predict
   (`neighbour_prediction`) are re-solved from that prediction; a re-solve is kept only where
   it reaches a better contrast. Steps 2 and 3 are the passes of one loop (`solve_passes`), so
   that the program holds one instance of the solve;
4. `window_curvature`: each window's curvature at its solution; `result_code`: one
   `WindowResult` per window; windows without a usable solve of their own are filled by
   `interpolate` from the good ones.

The core has three stages: `window_starts` (the start of step 2), `first_solves` (the rest of
step 2) and `finish_solves` (steps 3 and 4); a sweep runs them apart, each once per distinct
input (`STAGE_FIELDS`, `jaxdeblur.sweep`), and `estimate_windows` runs them in one program.

Every loss weights the warped events down near the sensor border (`KernelConfig.fov_taper`):
the field of view's edge does not move with the content. The warp is `config.motion_model`'s
(`_motion.AbstractMotionModel`, parameters `[N, P]`); the kernel stage gets its displacement at
the frame centre. `optx.minimise` runs with `throw=False`, so one bad window never aborts the
frame. The compiled entry point is `estimate_windows_jit`.
"""

import dataclasses
import functools
import typing

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import optimistix as optx

from ._compile import jit
from . import _contrast
from ._config import KernelConfig
from ._custom_types import Array, Float, Int
from ._motion import frame_centre
from ._trajectory import taper_weights
from ._windows import Windows


class WindowResult(eqx.Enumeration):
    """Outcome of one window's solve."""

    successful = "successful"
    max_steps_reached = "the solver ran out of steps; the best point found is kept"
    re_solved = "far from its neighbours; re-solved from their interpolation (better contrast)"
    too_few_events = "too few events; displacement interpolated from the neighbouring windows"
    solver_failed = "the solver failed; displacement interpolated from the neighbouring windows"
    nonfinite = "non-finite objective; displacement interpolated from the neighbouring windows"


#: Every `WindowResult` member's name, in declaration order.
RESULT_NAMES = ("successful", "max_steps_reached", "re_solved", "too_few_events",
                "solver_failed", "nonfinite")
#: Results whose displacement is the window's own solve (the others are interpolated).
OWN_RESULTS = ("successful", "max_steps_reached", "re_solved")


def result_names(result: WindowResult) -> tuple[str, ...]:
    """The member name of each window's code in a (host-side, `[N]`) `WindowResult`."""
    hits = [np.asarray(result == getattr(WindowResult, name)) for name in RESULT_NAMES]
    index = np.argmax(np.stack(hits), axis=0)
    return tuple(RESULT_NAMES[int(i)] for i in np.ravel(index))


class WindowSolution(eqx.Module):
    """What the jitted core returns, per window (arrays only, so it vmaps).

    Attributes:
        params: `[N, P]` motion-model parameters of each window (`Translation`: the
            displacement over the window, px).
        displacement: `[N, 2]` displacement of the content at the frame centre over each
            window, px (`v = displacement / T`).
        loss: `[N]` objective at the solution (negative normalised contrast, on the coarse
            solve canvas and a subset of the events: it ranks solutions).
        improvement: `[N]` relative contrast gain of the solution over zero motion.
        result: `[N]` `WindowResult`.
        steps: `[N]` solver steps (both passes).
        curvature: `[N, 2, 2]` Hessian of the loss in the displacement at the solution, per
            px^2 (central differences of its gradient, 0.5 px, on the coarse solve's canvas
            and events, scaled to the full loss): how well the events determine each direction
            (on anisotropic texture one eigenvalue is much larger: docs/algorithms.md, aperture
            problem).
        param_curvature: `[N, P, P]` the same Hessian in the motion model's parameters (what
            `curvature` is derived from; a kernel field converts it at other points).
    """

    params: Float[Array, "n p"]
    displacement: Float[Array, "n 2"]
    loss: Float[Array, " n"]
    improvement: Float[Array, " n"]
    result: WindowResult
    steps: Int[Array, " n"]
    curvature: Float[Array, "n 2 2"]
    param_curvature: Float[Array, "n p p"]


class Canvases(typing.NamedTuple):
    """The three IWE canvases of the solve: `fine` (full resolution: the refinement), `coarse`
    (`solve_scale`: the first solve, the ranking and the curvature), `start` (`grid_scale`:
    the initialisation)."""

    fine: _contrast.Canvas
    coarse: _contrast.Canvas
    start: _contrast.Canvas


#: One window's events: `(x, y, s, w)`, each `[L]` (positions px, normalised time, weights).
WindowEvents = tuple[Array, Array, Array, Array]


def make_canvases(sensor_size: tuple[int, int], config: KernelConfig) -> Canvases:
    """The canvases for a `(width, height)` sensor, each with a border for half of
    `max_displacement` of warp plus its smoothing radius."""
    margin = 0.5 * config.max_displacement
    radius = config.smoothing_radius
    fine = _contrast.make_canvas(sensor_size, margin=margin + radius)
    coarse = _contrast.make_canvas(
        sensor_size, margin=margin + radius * config.solve_scale, scale=config.solve_scale,
    )
    g_radius = config.grid_smoothing_radius
    start = _contrast.make_canvas(
        sensor_size, margin=margin + g_radius * config.grid_scale, scale=config.grid_scale,
    )
    return Canvases(fine, coarse, start)


def jitter_coordinates(
    x: Float[Array, "n l"], y: Float[Array, "n l"], key: Array
) -> tuple[Float[Array, "n l"], Float[Array, "n l"]]:
    """`x, y` plus uniform jitter in `[-0.5, 0.5)` px. One key per window and 1-D draws: an
    event's jitter depends on its window and its place in it, not on the padded length or the
    number of windows (a frame gives the same result alone or padded into a batch)."""
    n, length = x.shape

    def jitter(k):
        kx, ky = jr.split(k)
        return (jr.uniform(kx, (length,), jnp.float32, -0.5, 0.5),
                jr.uniform(ky, (length,), jnp.float32, -0.5, 0.5))

    jx, jy = jax.vmap(jitter)(jr.split(key, n))
    return x + jx, y + jy


def event_weights(p: Float[Array, "n l"], s: Float[Array, "n l"], config: KernelConfig):
    """`[N, L]` vote of each event: its polarity (`image="polarity"`) or 1 (`"count"`), 0 for
    padding, times the time taper of `s`."""
    w = p if config.image == "polarity" else jnp.abs(p)
    if config.taper != "none":
        w = w * taper_weights(s, config.taper)
    return w


def spread_indices(count: Int[Array, " n"], size: int, length: int) -> Int[Array, "n k"]:
    """`[N, min(size, length)]` indices of a subset spanning each window's `count` valid
    events evenly in time (not the first events), or all of them (then padding) when it has
    at most `size`: it depends on the window's own count, not on the padded `length`."""
    size = min(size, length)
    j = jnp.arange(size, dtype=jnp.float32)
    c = count[:, None].astype(jnp.float32)
    spaced = jnp.floor(j * (c / size)).astype(jnp.int32)
    return jnp.where(c > size, spaced, j.astype(jnp.int32))


def subset(events: WindowEvents, idx: Int[Array, " k"]) -> WindowEvents:
    """The events at `idx` (a `spread_indices` row: enough for a start, a scale, a ranking)."""
    return tuple(a[idx] for a in events)


def coarse_subset(events: WindowEvents, idx: Int[Array, " k"]) -> tuple[WindowEvents, Array]:
    """The coarse solve's subset and its weight fraction `f`: the subset's loss varies about
    `f` times as much as the full one's (see `curvature_scale`)."""
    sub = subset(events, idx)
    return sub, jnp.sum(sub[3] * sub[3]) / jnp.maximum(jnp.sum(events[3] * events[3]), 1e-12)


def window_loss(params, args, *, canvas: _contrast.Canvas, config: KernelConfig):
    """Negative contrast of the events `args = (x, y, s, w, sigma, scale)` warped by the
    motion model's `params` `[P]`, on `canvas`, divided by `scale`."""
    xa, ya, sa, wa, sigma, scale = args
    xw, yw = config.motion_model.warp(params, xa, ya, sa)
    return _contrast.warped_loss(
        xw, yw, wa, sigma, canvas, radius=config.smoothing_radius, objective=config.objective,
        fov_taper=config.fov_taper,
    ) / scale


def start_loss(params, events: WindowEvents, canvas: _contrast.Canvas, config: KernelConfig):
    """The grid start's loss (`grid_sigma`, the start canvas, no border taper)."""
    xa, ya, sa, wa = events
    xw, yw = config.motion_model.warp(params, xa, ya, sa)
    return _contrast.warped_loss(
        xw, yw, wa, config.grid_sigma, canvas, radius=config.grid_smoothing_radius,
        objective=config.objective,
    )


def quick_loss(params, events: WindowEvents, g_idx, canvases: Canvases, config: KernelConfig):
    """Unscaled loss on the coarse canvas and the start's subset: cheap, for comparisons."""
    return window_loss(params, (*subset(events, g_idx), config.sigma, 1.0),
                       canvas=canvases.coarse, config=config)


def initial_params(events: WindowEvents, g_idx, canvases: Canvases, config: KernelConfig):
    """`[P]` robust start of one window: the half-window correlation's translation
    (`init="correlation"`) or the best of the model's start grid (`init="grid"`)."""
    model = config.motion_model
    xg, yg, sg, wg = subset(events, g_idx)
    if config.init == "correlation":
        u0, _ = _contrast.half_window_correlation(
            xg, yg, sg, wg, config.grid_sigma, canvases.start,
            radius=config.grid_smoothing_radius, max_displacement=config.max_displacement,
        )
        return model.from_translation(u0)
    cands = jnp.asarray(model.start_grid(config.max_displacement, config.grid_step))
    losses = jax.lax.map(lambda q: start_loss(q, (xg, yg, sg, wg), canvases.start, config),
                         cands, batch_size=64)
    return cands[jnp.argmin(losses)]


def curvature_scale(p0, events: WindowEvents, g_idx, canvases: Canvases, config: KernelConfig):
    """`(scale, at_zero)`: the loss's mean curvature at the start `p0` (central differences of
    1 px along each parameter, on the start's subset, scaled to the full event set), and the
    `quick_loss` of no motion. Dividing the loss by `scale` makes the solver's unit initial
    Hessian about right (quasi-Newton steps in px); `at_zero` is the reference of the motion
    evidence (`solve_window`), evaluated with the probes (one instance of the loss)."""
    h = 1.0
    n_params = p0.shape[0]
    # Rows: p0, p0 + h e_0, p0 - h e_0, p0 + h e_1, p0 - h e_1, ..., then no motion.
    steps = np.zeros((2 * n_params + 1, n_params), np.float32)
    for i in range(n_params):
        steps[2 * i + 1, i], steps[2 * i + 2, i] = h, -h
    probes = jnp.concatenate([p0 + jnp.asarray(steps), jnp.zeros((1, n_params), p0.dtype)])
    pv = jax.vmap(lambda q: quick_loss(q, events, g_idx, canvases, config))(probes)
    total = pv[1]
    for i in range(2, 2 * n_params + 1):
        total = total + pv[i]
    curv = (1.0 / n_params) * (total - 2 * n_params * pv[0]) / h**2
    curv = jnp.maximum(jnp.abs(curv), 1e-3 * jnp.abs(pv[0]) + 1e-12)
    # The probe ran on a subset holding a fraction f of the weight: its parameter-dependent
    # part (event pairs, ~f^2, over the normalisation, ~f) is f times the full loss's.
    wg = subset(events, g_idx)[3]
    ww = events[3]
    return curv * jnp.sum(ww * ww) / jnp.maximum(jnp.sum(wg * wg), 1e-12), pv[-1]


def _make_solver(config: KernelConfig):
    if config.solver == "bfgs":
        return optx.BFGS(rtol=config.rtol, atol=config.atol)
    if config.solver == "nonlinear_cg":
        return optx.NonlinearCG(rtol=config.rtol, atol=config.atol)
    return optx.LevenbergMarquardt(rtol=config.rtol, atol=config.atol)


def run_solver(loss_fn, p0, args, config: KernelConfig, max_steps: int, kind: str | None = None):
    """One window's local solve of `loss_fn(params, args)` from `p0` with the solver `kind`
    (default `config.solver`); returns arrays only: `(params, ok, out_of_steps, steps)`."""
    kind = config.solver if kind is None else kind
    config = dataclasses.replace(config, solver=kind)
    solver = _make_solver(config)
    if kind == "least_squares":
        # Least-squares form: the residual is the loss's gradient, so Levenberg-Marquardt is a
        # damped Newton method on the stationarity condition (its Jacobian is the Hessian, by
        # reverse mode through the hand-written adjoint, hence jac="bwd"). It converges to the
        # stationary point of the basin it starts in: the start must be good (it is).
        def residual(u, a):
            return jax.grad(loss_fn)(u, a)

        sol = optx.least_squares(
            residual, solver, p0, args, options={"jac": "bwd"}, max_steps=max_steps, throw=False,
        )
    else:
        sol = optx.minimise(loss_fn, solver, p0, args, max_steps=max_steps, throw=False)
    ok = sol.result == optx.RESULTS.successful
    out_of_steps = sol.result == optx.RESULTS.nonlinear_max_steps_reached
    return sol.value, ok, out_of_steps, sol.stats["num_steps"]


def local_solve(p0, events: WindowEvents, c_idx, scale, canvases: Canvases, config: KernelConfig):
    """Coarse solve (coarse canvas, the `c_idx` subset of `coarse_events`), then a short
    full-resolution refinement with every event (`refine_steps`); `(params, ok,
    out_of_steps, steps)`."""
    coarse_loss = functools.partial(window_loss, canvas=canvases.coarse, config=config)
    fine_loss = functools.partial(window_loss, canvas=canvases.fine, config=config)
    args = (*events, config.sigma, scale)
    u, ok, oos, steps = p0, jnp.array(True), jnp.array(False), jnp.array(0)
    if config.solve_scale > 1:
        sub, f = coarse_subset(events, c_idx)
        c_args = (*sub, config.sigma, scale * f)
        # The least-squares form is a Newton method: it needs a start inside the peak's
        # concave region, so the coarse stage stays BFGS and it polishes (refinement).
        kind = "bfgs" if config.solver == "least_squares" else config.solver
        u, ok, oos, steps = run_solver(coarse_loss, u, c_args, config, config.max_steps, kind)
    if config.solve_scale == 1 or config.refine_steps > 0:
        n_fine = config.max_steps if config.solve_scale == 1 else config.refine_steps
        u, ok2, oos2, steps2 = run_solver(fine_loss, u, args, config, n_fine)
        if config.solve_scale > 1:
            # Running out of refinement steps is expected (the start is already close).
            ok, oos = ok & (ok2 | oos2), oos
        else:
            ok, oos = ok2, oos2
        steps = steps + steps2
    return u, ok, oos, steps


def solve_window(p0, scale, at_zero, x, y, s, w, g_idx, c_idx, *, canvases: Canvases,
                 config: KernelConfig):
    """One window, from its start `p0` `[P]` with the loss divided by `scale`, to its solution:
    `(params, ok, out_of_steps, steps, improvement, loss)`; `improvement` is the relative
    contrast gain of the solution over zero motion (the motion evidence: `at_zero` is the
    `quick_loss` of no motion), `loss` the solution's `quick_loss` (it ranks solutions)."""
    events = (x, y, s, w)
    u, ok, out_of_steps, steps = local_solve(p0, events, c_idx, scale, canvases, config)
    f = quick_loss(jax.lax.stop_gradient(u), events, g_idx, canvases, config)
    improvement = f / jnp.minimum(at_zero, -1e-12) - 1.0
    return u, ok, out_of_steps, steps, improvement, f


class SolveState(typing.NamedTuple):
    """Each window's solve so far (`[N, P]` params, `[N]` the rest; `scale` is the loss's
    divisor, `loss` the ranking loss, `re_solved` whether the consistency pass replaced the
    first solve)."""

    params: Array
    ok: Array
    out_of_steps: Array
    steps: Array
    improvement: Array
    scale: Array
    loss: Array
    re_solved: Array


class ConsistencyRule(typing.NamedTuple):
    """Which windows the consistency pass may re-solve: `enough` `[N]` (windows with enough
    events), and the distance from the neighbours' prediction beyond which a window is
    re-solved, `tolerance + relative * |prediction|` (px)."""

    enough: Array
    tolerance: Array
    relative: Array


def own_solves(state: SolveState, enough: Array) -> tuple[Array, Array]:
    """`[N]` flags: the solve is finite, and the window has a usable solve of its own."""
    finite = jnp.isfinite(state.loss) & jnp.all(jnp.isfinite(state.params), axis=-1)
    return finite, enough & finite & (state.ok | state.out_of_steps)


def pass_size(n: int, config: KernelConfig) -> int:
    """Windows solved together (vmapped) in one pass of `solve_passes`, for `n` windows:
    `config.window_batch`, at most `n`; by default 2 on a CPU and every window on an
    accelerator (`KernelConfig.window_batch`)."""
    batch = config.window_batch
    if batch is None:
        batch = 2 if jax.default_backend() == "cpu" else n
    return max(1, min(batch, n))


def resolve_count(n: int, config: KernelConfig) -> int:
    """Most windows the consistency pass re-solves (`max_resolve`, at most `n`)."""
    return max(0, min(config.max_resolve, n))


def first_pass_count(n: int, config: KernelConfig) -> int:
    """The passes of `solve_passes` that solve every window from its start."""
    return -(-n // pass_size(n, config))


def consistency_passes(n: int, config: KernelConfig) -> range:
    """The pass numbers of the consistency pass (none when off or with fewer than 3 windows)."""
    first = first_pass_count(n, config)
    count = -(-resolve_count(n, config) // pass_size(n, config))
    return range(first, first + (count if config.consistency and n >= 3 else 0))


class ConsistencyPicks(typing.NamedTuple):
    """The consistency pass's choice, made once from the first solves: `windows` `[R]` (the
    furthest from their neighbours' prediction first), `starts` `[R, P]` (the prediction),
    `flagged` `[R]` (beyond the rule's distance, or without a usable solve)."""

    windows: Array
    starts: Array
    flagged: Array


def consistency_picks(state: SolveState, rule: ConsistencyRule, count: int) -> ConsistencyPicks:
    """The `count` windows furthest from what their good neighbours predict (`[N]` state)."""
    _, own = own_solves(state, rule.enough)
    pred = neighbour_prediction(interpolate(state.params, own))
    dist = jnp.linalg.norm(state.params - pred, axis=-1)
    tol = rule.tolerance + rule.relative * jnp.linalg.norm(pred, axis=-1)
    flag = rule.enough & ((dist > tol) | ~own)
    _, pick = jax.lax.top_k(jnp.where(flag, dist / tol, -1.0), count)
    return ConsistencyPicks(pick, jax.lax.stop_gradient(pred[pick]), flag[pick])


def solve_passes(state: SolveState, passes: range, pre: "Prepared", starts: Float[Array, "n p"],
                 rule: ConsistencyRule, config: KernelConfig) -> SolveState:
    """The solves as passes of `pass_size` windows each (`k`), through one instance of the solve.

    Pass `i < first_pass_count(N, config)` solves windows `i k .. i k + k - 1` (those below `N`)
    from `starts`. The later passes are the consistency pass: the `max_resolve` windows furthest
    from what their good neighbours predict (`neighbour_prediction`, chosen once, from the first
    solves) are re-solved from that prediction, `k` per pass, where they are beyond `rule`'s
    distance or have no usable solve (and `rule.enough`); a re-solve is kept where it reaches a
    better contrast (or the window had no solve of its own). Each window's solve is the same
    whatever `k` (tested). One program holds one solve however many passes run: the solve is
    most of what it costs to compile (docs/results_notes.md, compiler options and program
    structure).
    """
    x, y, s, w = pre.events
    n, n_params = starts.shape
    k = pass_size(n, config)
    n_first = first_pass_count(n, config)
    n_resolve = resolve_count(n, config)
    n_picks = max(n_resolve, 1)  # the picks' array size (no consistency pass: one, unused)
    canvases = pre.canvases
    lanes = jnp.arange(k)

    def one_pass(i, carry: tuple[SolveState, ConsistencyPicks]) -> tuple[SolveState, ConsistencyPicks]:
        state, picks = carry
        is_first = i < n_first
        picks = jax.tree.map(lambda new, old: jnp.where(i == n_first, new, old),
                             consistency_picks(state, rule, n_picks), picks)
        # Each lane's window (N: none, where the passes run past the windows or the picks).
        slot = (i - n_first) * k + lanes
        in_picks = (slot >= 0) & (slot < n_resolve)
        slot = jnp.clip(slot, 0, n_picks - 1)
        first_idx = i * k + lanes
        idx = jnp.where(is_first, jnp.where(first_idx < n, first_idx, n),
                        jnp.where(in_picks, picks.windows[slot], n))
        active = (idx < n) & (is_first | picks.flagged[slot])
        at = jnp.minimum(idx, n - 1)
        p0 = jax.lax.stop_gradient(jnp.where(is_first, starts[at], picks.starts[slot]))
        events = (x[at], y[at], s[at], w[at])
        g_idx, c_idx = pre.g_idx[at], pre.c_idx[at]

        def solve(state: SolveState) -> SolveState:
            fresh, at_zero = jax.vmap(functools.partial(curvature_scale, canvases=canvases, config=config))(
                p0, events, g_idx)
            # A re-solve keeps its window's first scale (the same loss as the solve it competes with).
            scale = jax.lax.stop_gradient(jnp.where(is_first, fresh, state.scale[at]))
            u2, ok2, oos2, st2, imp2, f2 = jax.vmap(
                functools.partial(solve_window, canvases=canvases, config=config))(
                p0, scale, at_zero, *events, g_idx, c_idx)
            _, own = own_solves(state, rule.enough)
            finite2 = jnp.isfinite(f2) & jnp.all(jnp.isfinite(u2), axis=-1)
            better = finite2 & (ok2 | oos2) & ((f2 < state.loss[at]) | ~own[at])
            # Writes go to the windows solved (steps, first scale) or kept; the rest are dropped.
            solved = jnp.where(active, idx, n)
            kept = jnp.where(active & (is_first | better), idx, n)

            def put(field, idx, new):
                return field.at[idx].set(new, mode="drop")

            return SolveState(
                params=put(state.params, kept, u2), ok=put(state.ok, kept, ok2),
                out_of_steps=put(state.out_of_steps, kept, oos2),
                steps=put(state.steps, solved, jnp.where(is_first, 0, state.steps[at]) + st2),
                improvement=put(state.improvement, jnp.where(is_first, solved, n), imp2),
                scale=put(state.scale, solved, scale), loss=put(state.loss, kept, f2),
                re_solved=put(state.re_solved, jnp.where(is_first, n, kept), True),
            )

        return jax.lax.cond(jnp.any(active), solve, lambda st: st, state), picks

    no_picks = ConsistencyPicks(jnp.zeros(n_picks, jnp.int32), jnp.zeros((n_picks, n_params), starts.dtype),
                      jnp.zeros(n_picks, bool))
    return jax.lax.fori_loop(passes.start, passes.stop, one_pass, (state, no_picks))[0]


def window_curvature(params, x, y, s, w, c_idx, *, canvases: Canvases, config: KernelConfig):
    """`[P, P]` Hessian of the loss at `params` (central differences of its gradient, 0.5 px),
    on the coarse solve's canvas and subset (an eighth of the cost of the full loss at 65k
    events per window; the refit only needs the directions and their ratio), divided by the
    subset's weight fraction to approximate the full loss's curvature."""
    h = 0.5
    sub, f = coarse_subset((x, y, s, w), c_idx)
    args = (*sub, config.sigma, 1.0)
    g = jax.grad(functools.partial(window_loss, canvas=canvases.coarse, config=config))
    n = params.shape[0]
    step = h * jnp.eye(n)
    # One vmapped gradient (one instance in the program) at params + h e_i, then - h e_i.
    grads = jax.vmap(lambda q: g(q, args))(jnp.concatenate([params + step, params - step]))
    hm = ((grads[:n] - grads[n:]) / (2 * h)).T / jnp.maximum(f, 1e-12)
    return 0.5 * (hm + hm.T)


def interpolate(values: Float[Array, "n p"], good: Float[Array, " n"]) -> Float[Array, "n p"]:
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


def neighbour_prediction(u: Float[Array, "n p"]) -> Float[Array, "n p"]:
    """What the neighbours say window `i` should be, leaving `i` out (motion is smooth in
    time): the cubic through `i-2, i-1, i+1, i+2` inside, `(-u_{i-2} + 4 u_{i-1} + 4 u_{i+1} -
    u_{i+2}) / 6` (exact for cubic motion, so a turning path is not flagged), the mean of the
    two neighbours next to the ends, and the quadratic extrapolation from the three nearest at
    the ends. Fewer windows fall back to lower orders. numpy in, numpy out; jax in, jax out."""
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


def result_code(out_of_steps, re_solved, converged, finite, enough) -> WindowResult:
    """One window's code from scalar flags (later checks take precedence)."""
    R = WindowResult
    result = R.where(out_of_steps, R.max_steps_reached, R.successful)
    result = R.where(re_solved, R.re_solved, result)
    result = R.where(converged, result, R.solver_failed)
    result = R.where(finite, result, R.nonfinite)
    return R.where(enough, result, R.too_few_events)


class Prepared(typing.NamedTuple):
    """What every stage derives from the windows first: the jittered, weighted events
    (`[N, L]` each), the counts `[N]`, the canvases and the start's and the coarse solve's
    evenly spread subsets (`[N, grid_events]`, `[N, coarse_events]` indices)."""

    events: WindowEvents
    count: Int[Array, " n"]
    canvases: Canvases
    g_idx: Int[Array, "n g"]
    c_idx: Int[Array, "n c"]


def prepare(windows: Windows, config: KernelConfig, key: Array) -> Prepared:
    """The windows' arrays as the solve uses them (step 1 of the module docstring)."""
    x = jnp.asarray(windows.x, jnp.float32)
    y = jnp.asarray(windows.y, jnp.float32)
    s = jnp.asarray(windows.s, jnp.float32)
    p = jnp.asarray(windows.p, jnp.float32)
    count = jnp.asarray(windows.count)
    length = x.shape[1]
    if config.jitter:
        x, y = jitter_coordinates(x, y, key)
    w = event_weights(p, s, config)
    return Prepared(
        events=(x, y, s, w), count=count, canvases=make_canvases(windows.sensor_size, config),
        g_idx=spread_indices(count, config.grid_events, length),
        c_idx=spread_indices(count, config.coarse_events, length),
    )


# The core in three stages, so that a sweep computes each once per distinct input
# (`jaxdeblur.sweep`: a swept field a stage does not read leaves its output unchanged).
# `STAGE_FIELDS` names the continuous config fields each stage reads (a test checks it
# against the traced program).
STAGE_FIELDS = {
    "window_starts": ("grid_sigma",),
    "first_solves": ("sigma",),
    "finish_solves": ("sigma", "consistency_tolerance", "consistency_relative", "min_events"),
}


def window_starts(windows: Windows, config: KernelConfig, key: Array) -> Float[Array, "n p"]:
    """Stage 1: the `[N, P]` robust start of every window (`initial_params`)."""
    pre = prepare(windows, config, key)
    start = functools.partial(initial_params, canvases=pre.canvases, config=config)
    return jax.lax.stop_gradient(
        jax.vmap(lambda x, y, s, w, g: start((x, y, s, w), g))(*pre.events, pre.g_idx))


def first_solves(windows: Windows, config: KernelConfig, key: Array,
                 starts: Float[Array, "n p"]) -> SolveState:
    """Stage 2: every window's solve from `starts` (the first passes of `solve_passes`)."""
    pre = prepare(windows, config, key)
    n = starts.shape[0]
    # First passes do not read the consistency rule: a neutral one keeps the stage's inputs
    # to what it uses (`STAGE_FIELDS`).
    neutral = ConsistencyRule(jnp.ones(n, bool), jnp.float32(0.0), jnp.float32(0.0))
    return solve_passes(no_solves(starts), range(first_pass_count(n, config)), pre, starts,
                        neutral, config)


def finish_solves(windows: Windows, config: KernelConfig, key: Array,
                  first: SolveState) -> WindowSolution:
    """Stage 3: the consistency pass, the curvatures, the result codes and the fill of the
    windows without a usable solve of their own."""
    pre = prepare(windows, config, key)
    n = first.params.shape[0]
    state = solve_passes(first, consistency_passes(n, config), pre, first.params,
                         consistency_rule(pre, config), config)
    return finish(state, pre, windows.sensor_size, config)


def no_solves(starts: Float[Array, "n p"]) -> SolveState:
    """The state before the first pass (every window unsolved)."""
    n = starts.shape[0]
    false = jnp.zeros(n, bool)
    return SolveState(params=jnp.zeros_like(starts), ok=false, out_of_steps=false,
                      steps=jnp.zeros(n, jnp.int32), improvement=jnp.zeros(n, jnp.float32),
                      scale=jnp.ones(n, jnp.float32), loss=jnp.zeros(n, jnp.float32),
                      re_solved=false)


def consistency_rule(pre: Prepared, config: KernelConfig) -> ConsistencyRule:
    """The consistency pass's rule from the config (windows with `min_events` and more)."""
    return ConsistencyRule(pre.count.astype(jnp.float32) >= config.min_events,
                           config.consistency_tolerance, config.consistency_relative)


def finish(state: SolveState, pre: Prepared, sensor_size, config: KernelConfig) -> WindowSolution:
    """The curvatures, the result codes and the fill of the windows without a usable solve of
    their own."""
    model = config.motion_model
    x, y, s, w = pre.events
    enough = consistency_rule(pre, config).enough
    finite, own = own_solves(state, enough)
    u = state.params
    curv = functools.partial(window_curvature, canvases=pre.canvases, config=config)
    curvature = jax.vmap(curv)(jax.lax.stop_gradient(u), x, y, s, w, pre.c_idx)

    result = jax.vmap(result_code)(state.out_of_steps, state.re_solved, state.ok | state.out_of_steps,
                                   finite, enough)
    u = interpolate(jnp.where(own[:, None], u, 0.0), own)
    f = jnp.where(own, state.loss, jnp.nan)
    centre = frame_centre(sensor_size)
    displacement = jax.vmap(lambda q: model.displacement(q, centre))(u)
    centre_curvature = jax.vmap(lambda q, c: model.displacement_curvature(q, c, centre))(
        u, curvature)
    return WindowSolution(
        params=u, displacement=displacement, loss=f, improvement=state.improvement, result=result,
        steps=state.steps, curvature=centre_curvature, param_curvature=curvature,
    )


def estimate_windows(windows: Windows, config: KernelConfig, key: Array) -> WindowSolution:
    """Per-window motion by contrast maximisation, every window of the exposure in one program.

    Pure function of arrays: works under the caller's `jax.jit` and `jax.vmap` (e.g. over a
    config whose `sigma` is batched; tested). The objective itself (`_contrast.loss`) is
    differentiable in the displacement and in `sigma` (tested against finite differences); the
    returned `loss` and `improvement` are differentiable in the continuous config fields with
    the solution held fixed. Derivatives of the solved displacements themselves are not
    provided (the implicit-function adjoint would need forward mode through the hand-written
    reverse-mode adjoint). Use `estimate_windows_jit` for the compiled entry point (it passes
    the project's compiler options, `jaxdeblur.compiler_options()`; pass them to your own `jax.jit` too).
    It computes `finish_solves(first_solves(window_starts(...)))`, the three stages, with the
    first solves and the consistency pass in one loop (`solve_passes`).

    Arguments:
        windows: padded windows (`make_windows`): `[N, L]` positions px, normalised times,
            polarities (0 = padding), `[N]` counts.
        config: estimator settings (`config.motion_model` sets the warp).
        key: PRNG key of the sub-pixel jitter.

    Returns:
        A `WindowSolution` (displacement per window in px; divide by `T` for px/s).
    """
    starts = window_starts(windows, config, key)
    pre = prepare(windows, config, key)
    n = starts.shape[0]
    passes = range(consistency_passes(n, config).stop)  # the first passes and the consistency pass
    state = solve_passes(no_solves(starts), passes, pre, starts, consistency_rule(pre, config),
                         config)
    return finish(state, pre, windows.sensor_size, config)


# Counted (`num_traces`), so that tests can guard retracing across the frames of a recording.
_estimate_windows_counted = eqx.debug.assert_max_traces(estimate_windows, max_traces=None)


def _solution_structure() -> WindowSolution:
    """A `WindowSolution` of placeholders: the core's output structure, without tracing it."""
    return WindowSolution(params=0, displacement=0, loss=0, improvement=0, result=WindowResult.successful,
                          steps=0, curvature=0, param_curvature=0)


estimate_windows_jit = jit(_estimate_windows_counted, out_structure=_solution_structure)
#: The three stages compiled apart (`STAGE_FIELDS`: what a sweep runs once per distinct input).
STAGES_JIT = {name: jit(globals()[name]) for name in STAGE_FIELDS}


def num_traces() -> int:
    """How many times the per-frame estimator `estimate_windows_jit` has been traced (one per
    new window shape `[N, L]`, sensor size or static config)."""
    return eqx.debug.get_num_traces(_estimate_windows_counted)
