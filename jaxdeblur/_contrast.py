"""Contrast maximisation for one window: warp, image of warped events (IWE), objectives.

Paper section 3.1.1. Coordinates are px (x = column, y = row, pixel centres at integers); time
inside a window is normalised, `s = (t - t_ref) / T` in `[-1/2, 1/2]`, and the unknown is the
displacement of the content over the window, `u = v T` px (a unit step is then
one pixel, whatever the speed; docs/algorithms.md). The warp of eq. 1, `x' = x + (t_ref - t) v`, becomes
`x' = x - s u`.

The IWE lives on a canvas: the sensor, scaled by `1 / scale` (a coarse canvas for the grid
search), with a border of `pad` px on every side so that events warped over the sensor edge
still vote (dropping them would make the objective jump as they leave). Canvas pixel `(r, c)`
holds sensor position `(x, y) = ((c - pad) * scale, (r - pad) * scale)`.

Bilinear voting has a hand-written reverse-mode derivative (`jax.custom_vjp`): the adjoint of
bilinear voting is bilinear sampling, so the gradient with respect to the event positions is
one gather of the cotangent image (cheaper than autodiff through the scatter:
docs/calibration.md#objective-implementation). Everything else (smoothing, objectives) is plain JAX and
differentiates by autodiff, so gradients with respect to the smoothing sigma are exact too.
"""

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp

from ._bilinear import bilinear_weights, floor_split
from ._custom_types import Array, ArrayLike, Float

OBJECTIVES = ("variance", "gradient")

class Canvas(eqx.Module):
    """Geometry of an IWE canvas (all static: it decides shapes).

    Attributes:
        height, width: canvas size in canvas px, border included.
        pad: border in canvas px on each side.
        scale: sensor px per canvas px (1 = full resolution).
        sensor_size: `(width, height)` of the sensor, sensor px.
    """

    height: int = eqx.field(static=True)
    width: int = eqx.field(static=True)
    pad: int = eqx.field(static=True)
    scale: int = eqx.field(static=True)
    sensor_size: tuple[int, int] = eqx.field(static=True)


def make_canvas(sensor_size: tuple[int, int], *, margin: float, scale: int = 1) -> Canvas:
    """Canvas for a `(width, height)` sensor with room for `margin` sensor px of warp.

    The border also holds the smoothing kernel's support, so a blurred event never wraps.
    """
    w, h = sensor_size
    pad = int(-(-float(margin) // scale)) + 4
    return Canvas(
        height=-(-h // scale) + 2 * pad, width=-(-w // scale) + 2 * pad, pad=pad, scale=int(scale),
        sensor_size=(int(w), int(h)),
    )


# --------------------------------------------------------------------------------------------
# Bilinear voting with a hand-written adjoint.


def canvas_corners(xc, yc, height, width):
    """Flat index of the top-left corner, fractional parts and in-canvas mask (canvas px)."""
    i, j, fx, fy = floor_split(xc, yc, jnp)
    inside = (i >= 0) & (i <= width - 2) & (j >= 0) & (j <= height - 2)
    # Clamp so the (masked) gathers and scatters stay in bounds.
    idx = jnp.clip(j, 0, height - 2) * width + jnp.clip(i, 0, width - 2)
    return idx, fx, fy, inside


def stacked_weights(fx, fy):
    """`[n, 4]` bilinear corner weights (`_bilinear.CORNER_OFFSETS` order)."""
    return jnp.stack(bilinear_weights(fx, fy), axis=-1)


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def splat_bilinear(
    xc: Float[Array, " n"], yc: Float[Array, " n"], w: Float[Array, " n"], height: int, width: int
) -> Float[Array, "height width"]:
    """Bilinear voting: event `k` adds `w[k]` to the 4 pixels around `(xc[k], yc[k])`.

    Arguments:
        xc, yc: `[n]` positions in canvas px (column, row).
        w: `[n]` vote weights (polarity, 1, or 0 for padding).
        height, width: canvas size (static).

    Returns:
        `[height, width]` image. Events whose 4 pixels are not all on the canvas are dropped.
    """
    return _splat_fwd(xc, yc, w, height, width)[0]


def _splat_fwd(xc, yc, w, height, width):
    idx, fx, fy, inside = canvas_corners(xc, yc, height, width)
    wv = jnp.where(inside, w, 0.0)
    # One scatter of 4-wide rows into a [pixels, 4] array, then shift-and-add: faster on CPU
    # than four scatters of single values (one index computation, contiguous updates;
    # docs/calibration.md#objective-implementation).
    votes = wv[:, None] * stacked_weights(fx, fy)
    acc = jnp.zeros((height * width, 4), votes.dtype).at[idx].add(votes, mode="promise_in_bounds")
    acc = acc.reshape(height, width, 4)
    img = acc[..., 0]
    img = img.at[:, 1:].add(acc[:, :-1, 1])
    img = img.at[1:, :].add(acc[:-1, :, 2])
    img = img.at[1:, 1:].add(acc[:-1, :-1, 3])
    # Likewise keep consumers (e.g. shifted slices of a smoothing) from re-running it.
    img = jax.lax.optimization_barrier(img)
    return img, (idx, fx, fy, wv, inside)


def _splat_bwd(height, width, res, g):
    idx, fx, fy, wv, inside = res
    # Adjoint of shift-and-add: the 4 corner values of the cotangent at every top-left pixel,
    # gathered as one 4-wide row per event (faster under vmap than 4 separate
    # gathers: docs/calibration.md#objective-implementation).
    gp = jnp.pad(g, ((0, 1), (0, 1)))
    corners = jnp.stack([gp[:-1, :-1], gp[:-1, 1:], gp[1:, :-1], gp[1:, 1:]], axis=-1)
    c = corners.reshape(height * width, 4).at[idx].get(mode="promise_in_bounds")
    g00, g10, g01, g11 = c[:, 0], c[:, 1], c[:, 2], c[:, 3]
    # Bilinear sampling of the cotangent (d/dw) and its derivative along x and y (d/dx, d/dy).
    dw = jnp.sum(stacked_weights(fx, fy) * c, axis=-1)
    dx = wv * ((1 - fy) * (g10 - g00) + fy * (g11 - g01))
    dy = wv * ((1 - fx) * (g01 - g00) + fx * (g11 - g10))
    return dx, dy, jnp.where(inside, dw, 0.0)


splat_bilinear.defvjp(_splat_fwd, _splat_bwd)


# --------------------------------------------------------------------------------------------
# Smoothing and objectives.


def gaussian_taps(sigma: Float[ArrayLike, ""], radius: int) -> Float[Array, " 2*radius+1"]:
    """Normalised 1-D Gaussian taps on `[-radius, radius]` px (sigma in px, an array)."""
    sigma = jnp.asarray(sigma)
    if not jnp.issubdtype(sigma.dtype, jnp.floating):
        sigma = sigma.astype(jnp.float32)
    sigma = jnp.maximum(sigma, 1e-3)
    r = jnp.arange(-radius, radius + 1, dtype=sigma.dtype)
    taps = jnp.exp(-0.5 * (r / sigma) ** 2)
    return taps / jnp.sum(taps)


def smooth(img: Float[Array, "h w"], taps: Float[Array, " k"]) -> Float[Array, "h w"]:
    """Separable convolution with symmetric `taps`, zero outside (shifted slices: XLA fuses
    them; faster than `lax.conv` on CPU: docs/calibration.md#objective-implementation)."""
    r = (taps.shape[0] - 1) // 2
    if r == 0:
        return img * taps[0]
    h, w = img.shape
    p = jnp.pad(img, ((0, 0), (r, r)))
    img = sum(taps[j] * p[:, j : j + w] for j in range(2 * r + 1))
    # Materialise the first pass: fused into the second, XLA would recompute it per tap.
    img = jax.lax.optimization_barrier(img)
    p = jnp.pad(img, ((r, r), (0, 0)))
    return sum(taps[j] * p[j : j + h, :] for j in range(2 * r + 1))


def warp(
    x: Float[Array, " n"], y: Float[Array, " n"], s: Float[Array, " n"], u: Float[Array, "2"]
) -> tuple[Float[Array, " n"], Float[Array, " n"]]:
    """Eq. 1 in window units: `x' = x - s u` (x, y px; s normalised time; u px per window)."""
    return x - s * u[0], y - s * u[1]


def iwe(
    u: Float[Array, "2"],
    x: Float[Array, " n"],
    y: Float[Array, " n"],
    s: Float[Array, " n"],
    w: Float[Array, " n"],
    canvas: Canvas,
) -> Float[Array, "h w"]:
    """Image of warped events (eq. 2) with bilinear voting, on `canvas` (not smoothed).

    Arguments:
        u: `[2]` displacement over the window, sensor px.
        x, y: `[n]` event positions, sensor px (jittered or not).
        s: `[n]` normalised time `(t - t_ref) / T`.
        w: `[n]` weights: polarity for the paper's IWE, 1 for a count image, 0 for padding.
        canvas: the canvas geometry.
    """
    xc, yc = canvas_positions(*warp(x, y, s, u), canvas)
    return splat_bilinear(xc, yc, w, canvas.height, canvas.width)


def canvas_positions(
    x: Float[Array, " n"], y: Float[Array, " n"], canvas: Canvas
) -> tuple[Float[Array, " n"], Float[Array, " n"]]:
    """Sensor px positions `x, y` `[n]` in canvas px (`canvas.scale`, `canvas.pad`)."""
    inv = 1.0 / canvas.scale
    return x * inv + canvas.pad, y * inv + canvas.pad


def canvas_taps(sigma: Float[ArrayLike, ""], canvas: Canvas, radius: int) -> Float[Array, " k"]:
    """Gaussian taps of a smoothing of `sigma` sensor px on the canvas (`radius` canvas px)."""
    return gaussian_taps(jnp.asarray(sigma) / canvas.scale, radius)


def fov_weights(
    xw: Float[Array, " n"], yw: Float[Array, " n"], sensor_size: tuple[int, int], taper: float
) -> Float[Array, " n"]:
    """Weights of warped events that fade to 0 at the sensor's border, over `taper` px.

    The sensor's field of view is a structure that does not move with the content: warped by
    `u`, the events of a window fill the sensor rectangle shifted by `-s u` at each time `s`,
    so the IWE has an edge at the border that is sharpest at `u = 0`. On scenes whose texture
    constrains one direction weakly that edge pulls the estimate towards zero along it
    (docs/calibration.md#fov_taper).
    Weighting each event by where it lands (warped position, so the weight is fixed in the
    IWE's frame) hides the edge: a smoothstep `3 t^2 - 2 t^3` (`t` the distance to the nearest
    border over `taper`, clipped to [0, 1]) in x times one in y; 1 beyond `taper` px (cheaper
    than a ramp of each of the four distances: docs/calibration.md#fov_taper).

    Arguments:
        xw, yw: `[n]` warped positions, sensor px.
        sensor_size: `(width, height)` px.
        taper: ramp width, px (> 0).
    """
    w, h = sensor_size

    def ramp(d):
        t = jnp.clip(d / taper, 0.0, 1.0)
        return t * t * (3.0 - 2.0 * t)

    # Pixel centres are at integers: the sensor covers [-1/2, w - 1/2] x [-1/2, h - 1/2].
    return ramp(jnp.minimum(xw + 0.5, w - 0.5 - xw)) * ramp(jnp.minimum(yw + 0.5, h - 0.5 - yw))


def contrast(img: Float[Array, "h w"], objective: str) -> Float[Array, ""]:
    """Unnormalised contrast of a smoothed IWE, computed directly (the reference form):
    sum of squared deviations from the mean (`"variance"`, the paper's) or sum of squared
    forward differences (`"gradient"`)."""
    if objective == "variance":
        d = img - jnp.mean(img)
        return jnp.sum(d * d)
    if objective == "gradient":
        gx = img[:, 1:] - img[:, :-1]
        gy = img[1:, :] - img[:-1, :]
        return jnp.sum(gx * gx) + jnp.sum(gy * gy)
    raise ValueError(f"unknown objective {objective!r}; expected one of {OBJECTIVES}")


# --------------------------------------------------------------------------------------------
# The objective as a quadratic form in the IWE, with a fused hand-written adjoint.
#
# Both objectives are quadratic in the unsmoothed IWE H: with G the smoothing (a symmetric
# matrix: symmetric taps, zero outside),
#     variance:  sum (G H - mean)^2 = H' G'G H - (sum H)^2 / P,   G'G = convolution by taps*taps
#     gradient:  sum |D G H|^2      = H' G D'D G H
# (exact while the smoothed IWE's support stays on the canvas, which the border ensures). So
# value = H' M H - c (sum H)^2 / P and its gradient image is 2 (M H - c sum H / P): one
# application of M serves the value and the gradient, and bilinear sampling of that image at
# the warped events gives the gradient with respect to their positions. Autodiff of the same
# computation transposes every shifted slice of the smoothing, so one operator application serving value
# and gradient is cheaper (docs/calibration.md#objective-implementation).


def _apply_operator(img, taps, objective):
    """`M H` for the objective's quadratic form (see above); `taps` are the smoothing's."""
    if objective == "variance":
        return smooth(img, jnp.convolve(taps, taps))
    if objective == "gradient":
        b = smooth(img, taps)
        dx = b[:, 1:] - b[:, :-1]
        dy = b[1:, :] - b[:-1, :]
        # D'D b: the transposes of the forward differences (zero beyond the ends).
        lap = jnp.pad(dx, ((0, 0), (1, 0))) - jnp.pad(dx, ((0, 0), (0, 1)))
        lap = lap + jnp.pad(dy, ((1, 0), (0, 0))) - jnp.pad(dy, ((0, 1), (0, 0)))
        return smooth(lap, taps)
    raise ValueError(f"unknown objective {objective!r}; expected one of {OBJECTIVES}")


def _quadratic_value(img, mimg, objective):
    q = jnp.vdot(img, mimg)
    if objective == "variance":
        q = q - jnp.sum(img) ** 2 / img.size
    return q


@functools.partial(jax.custom_vjp, nondiff_argnums=(4, 5, 6))
def quadratic_contrast(
    xc: Float[Array, " n"],
    yc: Float[Array, " n"],
    w: Float[Array, " n"],
    taps: Float[Array, " k"],
    height: int,
    width: int,
    objective: str,
) -> Float[Array, ""]:
    """Unnormalised contrast of the smoothed bilinear IWE of events at canvas positions
    `(xc, yc)` with weights `w`, smoothing `taps` (symmetric), canvas `height x width`.

    Equals `contrast(smooth(splat_bilinear(...), taps), objective)` while the smoothed image
    stays on the canvas. Differentiable in `xc, yc, w` (hand-written adjoint) and `taps`.
    """
    return _qc_fwd(xc, yc, w, taps, height, width, objective)[0]


def _qc_fwd(xc, yc, w, taps, height, width, objective):
    img, splat_res = _splat_fwd(xc, yc, w, height, width)
    mimg = _apply_operator(img, taps, objective)
    return _quadratic_value(img, mimg, objective), (splat_res, img, mimg, taps)


def _qc_bwd(height, width, objective, res, g):
    splat_res, img, mimg, taps = res
    grad_img = mimg
    if objective == "variance":
        grad_img = grad_img - jnp.sum(img) / img.size
    dx, dy, dw = _splat_bwd(height, width, splat_res, (2.0 * g) * grad_img)
    # Cotangent of the taps by autodiff of the image-only part (XLA drops it when unused).
    _, taps_vjp = jax.vjp(
        lambda t: _quadratic_value(img, _apply_operator(img, t, objective), objective), taps
    )
    (dtaps,) = taps_vjp(g)
    return dx, dy, dw, dtaps


quadratic_contrast.defvjp(_qc_fwd, _qc_bwd)


def loss(
    u: Float[Array, "2"],
    x: Float[Array, " n"],
    y: Float[Array, " n"],
    s: Float[Array, " n"],
    w: Float[Array, " n"],
    sigma: Float[ArrayLike, ""],
    canvas: Canvas,
    *,
    radius: int,
    objective: str = "variance",
    fov_taper: float = 0.0,
) -> Float[Array, ""]:
    """Negative contrast of the smoothed IWE, normalised by the summed squared weights.

    Minimising it maximises contrast. The normalisation (the number of valid events for
    polarity or count images) keeps values near 1 across event counts and canvas scales.
    `sigma` is the smoothing in sensor px (an array: sweeping it does not recompile); on a
    coarse canvas it is divided by the scale.

    Arguments:
        u: `[2]` displacement over the window, px.
        x, y, s, w: `[n]` as in `iwe`.
        sigma: Gaussian smoothing of the IWE, sensor px.
        canvas: the canvas geometry (static).
        radius: half-width of the smoothing kernel, canvas px (static).
        objective: `"variance"` or `"gradient"` (static).
        fov_taper: > 0: weight events by `fov_weights` over this many px (static); the
            normalisation keeps the unweighted sum, so values stay comparable across `u`.
    """
    xw, yw = warp(x, y, s, u)
    return warped_loss(xw, yw, w, sigma, canvas, radius=radius, objective=objective,
                       fov_taper=fov_taper)


def warped_loss(
    xw: Float[Array, " n"],
    yw: Float[Array, " n"],
    w: Float[Array, " n"],
    sigma: Float[ArrayLike, ""],
    canvas: Canvas,
    *,
    radius: int,
    objective: str = "variance",
    fov_taper: float = 0.0,
) -> Float[Array, ""]:
    """`loss` of events already warped to `xw, yw` `[n]` sensor px (any motion model's warp;
    differentiable in the positions)."""
    xc, yc, w, taps, norm = loss_inputs(xw, yw, w, sigma, canvas, radius=radius,
                                        fov_taper=fov_taper)
    q = quadratic_contrast(xc, yc, w, taps, canvas.height, canvas.width, objective)
    return -q / norm


def loss_inputs(xw, yw, w, sigma, canvas: Canvas, *, radius: int, fov_taper: float):
    """`(xc, yc, w, taps, norm)` of `warped_loss`: canvas positions `[n]`, vote weights `[n]`
    (field-of-view tapered when `fov_taper > 0`), smoothing taps and the normalisation."""
    norm = jnp.maximum(jnp.sum(w * w), 1.0)
    if fov_taper > 0:
        w = w * fov_weights(xw, yw, canvas.sensor_size, fov_taper)
    xc, yc = canvas_positions(xw, yw, canvas)
    return xc, yc, w, canvas_taps(sigma, canvas, radius), norm


# --------------------------------------------------------------------------------------------
# Initialisation by cross-correlation of the two half-windows.


def half_window_correlation(
    x: Float[Array, " n"],
    y: Float[Array, " n"],
    s: Float[Array, " n"],
    w: Float[Array, " n"],
    sigma: Float[ArrayLike, ""],
    canvas: Canvas,
    *,
    radius: int,
    max_displacement: float,
) -> tuple[Float[Array, "2"], Float[Array, ""]]:
    """Displacement maximising a two-time-bin contrast, for every candidate at once.

    Collapse the events of each half of the window onto its centre time (`s = -1/4` and
    `+1/4`): warped by `u`, the two half-images move by `+-u/4`, so the contrast of their sum is
    `|A|^2 + |B|^2 + 2 R(u/2)` with `R(delta) = sum_p A(p) B(p + delta)` their cross-correlation.
    One FFT correlation therefore scores every displacement on the canvas grid (a grid search
    over `u` with step `2 * canvas.scale` px, exhaustive within `max_displacement`), and a
    parabola through the peak and its neighbours refines it below the grid step.

    Arguments:
        x, y, s, w: `[n]` as in `iwe`.
        sigma: smoothing of the half-images, sensor px.
        canvas: canvas geometry (its border must hold `max_displacement / 2` px of shift).
        radius: smoothing half-width, canvas px (static).
        max_displacement: largest `|u|` per axis searched, px (static).

    Returns:
        `(u, gain)`: `[2]` px displacement over the window, and the relative contrast gain of the
        two-bin image at `u` over `u = 0` (near 0: no measurable motion).
    """
    early = jnp.where(s < 0, w, 0.0)
    late = jnp.where(s < 0, 0.0, w)
    inv = 1.0 / canvas.scale
    xc, yc = canvas_positions(x, y, canvas)
    taps = canvas_taps(sigma, canvas, radius)
    a = smooth(splat_bilinear(xc, yc, early, canvas.height, canvas.width), taps)
    b = smooth(splat_bilinear(xc, yc, late, canvas.height, canvas.width), taps)
    a = a - jnp.mean(a)
    b = b - jnp.mean(b)
    # R(delta) at delta = (dy, dx) via FFT; the canvas border keeps circular wrap out of the
    # searched range |delta| <= max_displacement / 2.
    r = jnp.fft.irfft2(jnp.conj(jnp.fft.rfft2(a)) * jnp.fft.rfft2(b), s=a.shape)
    m = int(math.ceil(0.5 * max_displacement * inv))
    r = jnp.roll(r, (m + 1, m + 1), axis=(0, 1))[: 2 * m + 3, : 2 * m + 3]  # delta in [-m-1, m+1]
    inner = r[1:-1, 1:-1]
    k = jnp.argmax(inner)
    i, j = jnp.unravel_index(k, inner.shape)
    i = i + 1
    j = j + 1

    def vertex(lo, mid, hi):
        den = lo - 2 * mid + hi
        off = jnp.where(den < 0, 0.5 * (lo - hi) / jnp.where(den < 0, den, -1.0), 0.0)
        return jnp.clip(off, -0.5, 0.5)

    dy = (i - (m + 1)).astype(jnp.float32) + vertex(r[i - 1, j], r[i, j], r[i + 1, j])
    dx = (j - (m + 1)).astype(jnp.float32) + vertex(r[i, j - 1], r[i, j], r[i, j + 1])
    u = 2.0 * canvas.scale * jnp.stack([dx, dy]).astype(jnp.float32)
    base = jnp.sum(a * a) + jnp.sum(b * b)
    gain = 2.0 * (r[i, j] - r[m + 1, m + 1]) / jnp.maximum(base + 2.0 * r[m + 1, m + 1], 1e-12)
    return u, gain
