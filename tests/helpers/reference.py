"""Direct (unfused) forms of the contrast core, written for autodiff: the references the
hand-written adjoints and the fused objective are tested against."""

import jax.numpy as jnp

from jaxdeblur._contrast import (
    canvas_corners,
    contrast,
    loss_inputs,
    smooth,
    stacked_weights,
    warp,
)


def splat_bilinear_reference(xc, yc, w, height, width):
    """`splat_bilinear` without its custom adjoint (four plain scatters)."""
    idx, fx, fy, inside = canvas_corners(xc, yc, height, width)
    wv = jnp.where(inside, w, 0.0)
    b = stacked_weights(fx, fy) * wv[:, None]
    img = jnp.zeros(height * width, b.dtype)
    for k, off in enumerate((0, 1, width, width + 1)):
        img = img.at[idx + off].add(b[:, k])
    return img.reshape(height, width)


def loss_reference(u, x, y, s, w, sigma, canvas, *, radius, objective="variance", fov_taper=0.0):
    """`loss` computed directly (IWE, smoothing, `contrast`) with autodiff through a plain
    scatter."""
    xw, yw = warp(x, y, s, u)
    xc, yc, w, taps, norm = loss_inputs(xw, yw, w, sigma, canvas, radius=radius,
                                        fov_taper=fov_taper)
    img = smooth(splat_bilinear_reference(xc, yc, w, canvas.height, canvas.width), taps)
    return -contrast(img, objective) / norm
