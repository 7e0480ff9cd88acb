"""Velocity fit, integration and the dense displacement curve (paper section 3.1.3, eq. 5).

Per interval `i` (`[t_begin + i D, t_begin + (i + 1) D]`, centred on `t_i`) the velocity is a
quadratic in `tau = (t - t_i) / D`, fitted (x and y separately) through `v_{i-1}, v_i, v_{i+1}`
at `tau = -1, 0, 1`; the first and last intervals use the one-sided fits through samples
`0, 1, 2` and `N-3, N-2, N-1`; `N = 2` falls back to a line, `N = 1` to a constant. Integrating
over the interval (eq. 5) gives closed forms for equally spaced samples:

    interior:  d_i     = D (v_{i-1} + 22 v_i + v_{i+1}) / 24
    first:     d_0     = D (25 v_0 - 2 v_1 + v_2) / 24
    last:      d_{N-1} = D (25 v_{N-1} - 2 v_{N-2} + v_{N-3}) / 24

The position curve is the running integral of these quadratics (continuous across interval
ends), shifted so that it is 0 at mid-exposure (docs/contract.md: `d(t_mid) = 0`).

All functions are pure JAX (jit, vmap and grad work; shapes are static) and, given numpy
arrays, run in numpy instead (float64, no dispatch cost: the host side of `estimate_kernel`).
"""

import math

import jax.numpy as jnp
import numpy as np

from ._custom_types import Array, ArrayLike, Float


def _xp(*arrays):
    """numpy for numpy inputs (host, float64), jax.numpy otherwise (traced or jax arrays)."""
    return np if all(isinstance(a, (np.ndarray, np.generic, float, int)) for a in arrays) else jnp


def quadratic_coefficients(
    velocities: Float[ArrayLike, "n 2"],
) -> tuple[Float[Array, "n 2"], Float[Array, "n 2"], Float[Array, "n 2"]]:
    """Coefficients `(a, b, c)` of `v_i(tau) = a + b tau + c tau^2` for every interval.

    Arguments:
        velocities: `[N, 2]` velocity samples at the window centres, any unit (px/s).

    Returns:
        Three `[N, 2]` arrays in the unit of `velocities`; `tau = (t - t_i) / D`.
    """
    xp = _xp(velocities)
    v = xp.asarray(velocities)
    n = v.shape[0]
    if v.ndim != 2 or v.shape[1] != 2 or n < 1:
        raise ValueError(f"velocities must have shape [N, 2] with N >= 1, got {v.shape}")
    a = v
    if n == 1:
        z = xp.zeros_like(v)
        return a, z, z
    if n == 2:
        slope = xp.broadcast_to(v[1] - v[0], v.shape)
        return a, slope, xp.zeros_like(v)
    # Interior: through v_{i-1}, v_i, v_{i+1} at tau = -1, 0, 1.
    b = 0.5 * (v[2:] - v[:-2])
    c = 0.5 * (v[2:] - 2 * v[1:-1] + v[:-2])
    # One-sided fits at the ends: samples at tau = 0, 1, 2 (first) and -2, -1, 0 (last).
    b = xp.concatenate([0.5 * (-3 * v[:1] + 4 * v[1:2] - v[2:3]), b,
                        0.5 * (3 * v[-1:] - 4 * v[-2:-1] + v[-3:-2])])
    c = xp.concatenate([0.5 * (v[:1] - 2 * v[1:2] + v[2:3]), c,
                        0.5 * (v[-1:] - 2 * v[-2:-1] + v[-3:-2])])
    return a, b, c


TAPERS = ("none", "triangle", "hann")


def taper_weights(s: Float[ArrayLike, "..."], taper: str) -> Float[Array, "..."]:
    """Event weight by normalised time `s` in `[-1/2, 1/2]`: 1 (`"none"`), `1 - 2|s|`
    (`"triangle"`) or `cos^2(pi s)` (`"hann"`)."""
    xp = _xp(s)
    s = xp.asarray(s)
    if taper == "none":
        return xp.ones_like(s)
    if taper == "triangle":
        return xp.clip(1.0 - 2.0 * xp.abs(s), 0.0, 1.0)
    if taper == "hann":
        return xp.cos(np.pi * xp.clip(s, -0.5, 0.5)) ** 2
    raise ValueError(f"unknown taper {taper!r}; expected one of {TAPERS}")


def regression_factor(taper: str = "none") -> float:
    """`kappa` in `slope = v(t_i) + kappa v'' T^2`: the bias of a (weighted) least-squares line
    fitted to motion over a window of length `T`, `<s^4>_w / (6 <s^2>_w)` for time weights `w`
    on `s in [-1/2, 1/2]`: 1/40 untapered, 1/60 triangle, 0.0131 Hann (the chord would be 1/24:
    docs/calibration.md#midpoint_correction-and-regression_factor)."""
    if taper == "none":
        return 1.0 / 40.0
    if taper == "triangle":
        return 1.0 / 60.0
    if taper == "hann":
        # <s^2> = 1/12 - 1/(2 pi^2), <s^4> = 1/80 - 1/(4 pi^2) + 3/(2 pi^4) for cos^2(pi s).
        pi2 = math.pi**2
        m2 = 1.0 / 12.0 - 1.0 / (2.0 * pi2)
        m4 = 1.0 / 80.0 - 1.0 / (4.0 * pi2) + 3.0 / (2.0 * pi2**2)
        return m4 / (6.0 * m2)
    raise ValueError(f"unknown taper {taper!r}; expected one of {TAPERS}")


def point_velocities(
    window_velocities: Float[ArrayLike, "n 2"],
    length_ratio: Float[ArrayLike, ""],
    *,
    taper: str = "none",
    cos_turn: Float[ArrayLike, "2"] = (1.0, 1.0),
) -> Float[Array, "n 2"]:
    """Velocities at the window centres from the windows' linear-warp estimates.

    Contrast maximisation over a window of length `T` measures roughly the least-squares slope
    of the motion over the window, `v(t_i) + kappa v'' T^2` (`regression_factor`), not
    `v(t_i)`: on curved paths a relative bias of `kappa (omega T)^2` for a turn rate `omega`
    (untapered, 1 % at 36 degrees of turn per window). The paper's quadratic fit (eq. 5)
    treats `v_i` as samples at `t_i`, so this removes the bias with the second difference across
    windows: `v(t_i) = v_i - kappa (T / D)^2 (v_{i-1} - 2 v_i + v_{i+1})`. At the end windows
    (`N >= 4`) the sequence is extended by one sample each side with the recurrence of
    `_estimate.turning_differences` for the per-axis turn cosines `cos_turn` (the refit's
    motion model; 1 = cubic extrapolation, the same as extrapolating the second difference
    linearly); `N = 3` copies the neighbour's second difference; `N < 3` returns the input.

    Arguments:
        window_velocities: `[N, 2]` px/s, one per window.
        length_ratio: `T / D`.
        taper: the event time weighting used by the estimate (static).
        cos_turn: `[2]` cosine of the turn per window, x and y.
    """
    xp = _xp(window_velocities, length_ratio)
    v = xp.asarray(window_velocities)
    n = v.shape[0]
    if n < 3:
        return v
    if n >= 4:
        # (1 - 2 c L + L^2)^2 v = 0 solved for the sample before the first (and after the last).
        c = xp.asarray(cos_turn, dtype=v.dtype)

        def ghost(v0, v1, v2, v3):  # the sample one step beyond v0, from v0 inwards
            return 4 * c * v0 - (4 * c * c + 2) * v1 + 4 * c * v2 - v3

        v_ext = xp.concatenate([ghost(v[0], v[1], v[2], v[3])[None], v,
                                ghost(v[-1], v[-2], v[-3], v[-4])[None]])
        d2 = v_ext[:-2] - 2 * v_ext[1:-1] + v_ext[2:]
    else:
        d2 = v[:-2] - 2 * v[1:-1] + v[2:]
        d2 = xp.concatenate([d2[:1], d2, d2[-1:]])
    return v - regression_factor(taper) * xp.asarray(length_ratio) ** 2 * d2


def interval_displacements(
    velocities: Float[ArrayLike, "n 2"], spacing: Float[ArrayLike, ""]
) -> Float[Array, "n 2"]:
    """Eq. 5: displacement `d_i` px over each interval of length `spacing = D` s.

    Arguments:
        velocities: `[N, 2]` px/s at the window centres.
        spacing: `D`, s.
    """
    xp = _xp(velocities, spacing)
    a, _, c = quadratic_coefficients(velocities)
    return xp.asarray(spacing) * (a + c / 12.0)


def position_in_interval(a, b, c, tau, spacing):
    """Integral of the quadratic from `tau = -1/2` to `tau`, px (`tau` broadcasts)."""
    return spacing * (a * (tau + 0.5) + b * (tau**2 - 0.25) / 2 + c * (tau**3 + 0.125) / 3)


def dense_trajectory(
    velocities: Float[ArrayLike, "n 2"],
    spacing: Float[ArrayLike, ""],
    *,
    samples_per_interval: int,
) -> tuple[Float[Array, " m"], Float[Array, "m 2"]]:
    """The content's position curve, sampled at equal time steps over the exposure.

    Arguments:
        velocities: `[N, 2]` px/s at the window centres `t_i`.
        spacing: `D`, s.
        samples_per_interval: `S`, time steps per interval (static).

    Returns:
        `(times, displacements)`: `[N S + 1]` times in s relative to `t_begin`, and
        `[N S + 1, 2]` px positions relative to the position at mid-exposure (so 0 there).
    """
    xp = _xp(velocities, spacing)
    spacing = xp.asarray(spacing)
    a, b, c = quadratic_coefficients(velocities)
    n = a.shape[0]
    S = int(samples_per_interval)
    d = spacing * (a + c / 12.0)
    start = xp.concatenate([xp.zeros((1, 2), d.dtype), xp.cumsum(d, axis=0)[:-1]])
    tau = -0.5 + xp.arange(S, dtype=a.dtype) / S  # [S]
    pos = start[:, None, :] + position_in_interval(
        a[:, None, :], b[:, None, :], c[:, None, :], tau[None, :, None], spacing
    )  # [N, S, 2]
    pos = xp.concatenate([pos.reshape(n * S, 2), (start[-1] + d[-1])[None]], axis=0)
    # Mid-exposure: t = N D / 2 lies in interval k at tau_mid (k = N//2, tau = -1/2, for even N).
    k = n // 2
    tau_mid = 0.0 if n % 2 else -0.5
    mid = start[k] + position_in_interval(a[k], b[k], c[k], tau_mid, spacing)
    times = spacing * xp.arange(n * S + 1, dtype=a.dtype) / S
    return times, pos - mid


def samples_for(velocities: np.ndarray, spacing: float, *, max_step: float = 0.25) -> int:
    """Time steps per interval so that no step moves more than `max_step` px (host side)."""
    v = np.asarray(velocities, np.float64)
    vmax = float(np.max(np.abs(v))) if v.size else 0.0
    # The quadratic can exceed its samples between them; 1.5x covers the one-sided ends.
    return int(max(4, np.ceil(1.5 * vmax * float(spacing) / max_step)))
