"""Host refit of the windows' displacements: curvature-weighted, with a turning-motion penalty.

`curvature_weighted_fit` takes each window's `[N, 2]` displacement and `[N, 2, 2]` curvature
(`_solve.WindowSolution`) and returns the displacements the trajectory stage integrates: a
direction a window barely determines (the aperture problem on anisotropic texture) follows its
neighbours along a path that may turn at a fitted rate; windows the model cannot follow are
down-weighted; windows not at a contrast maximum get no weight. numpy, float64.
"""

import functools

import numpy as np
import scipy.linalg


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
#: (px along a window's best-determined direction) below which nothing counts as an outlier
#: (docs/calibration.md#robust_passes-outlier_scale-residual_floor).
ROBUST_PASSES, OUTLIER_SCALE, RESIDUAL_FLOOR = 2, 3.0, 0.05
#: A window whose curvature has an eigenvalue below `-SADDLE_RATIO` times its largest is not at
#: a maximum and gets no weight (flat directions within noise stay above it, a failed solve
#: falls far below; docs/calibration.md#saddle_ratio).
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
