"""Derivative filters on the latent grid and a Fourier-domain preconditioned CG solver."""

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

# The five derivative filters of Cho et al.'s prior, all circular on the latent grid (the wrap
# joins two bands of unknowns, which have no data term, so it costs nothing at the frame).


def dx(x: Float[Array, "H W"]) -> Float[Array, "H W"]:
    """Forward difference along columns, `x[i, j+1] - x[i, j]`."""
    return jnp.roll(x, -1, axis=1) - x


def dy(x: Float[Array, "H W"]) -> Float[Array, "H W"]:
    """Forward difference along rows, `x[i+1, j] - x[i, j]`."""
    return jnp.roll(x, -1, axis=0) - x


def dx_t(r: Float[Array, "H W"]) -> Float[Array, "H W"]:
    """Adjoint of `dx`."""
    return jnp.roll(r, 1, axis=1) - r


def dy_t(r: Float[Array, "H W"]) -> Float[Array, "H W"]:
    """Adjoint of `dy`."""
    return jnp.roll(r, 1, axis=0) - r


def dxx(x: Float[Array, "H W"]) -> Float[Array, "H W"]:
    """Second difference along columns (self-adjoint)."""
    return jnp.roll(x, -1, axis=1) - 2.0 * x + jnp.roll(x, 1, axis=1)


def dyy(x: Float[Array, "H W"]) -> Float[Array, "H W"]:
    """Second difference along rows (self-adjoint)."""
    return jnp.roll(x, -1, axis=0) - 2.0 * x + jnp.roll(x, 1, axis=0)


def dxy(x: Float[Array, "H W"]) -> Float[Array, "H W"]:
    """Mixed difference `dy(dx(x))`."""
    return dy(dx(x))


def dxy_t(r: Float[Array, "H W"]) -> Float[Array, "H W"]:
    """Adjoint of `dxy`."""
    return dx_t(dy_t(r))


FIRST = ((dx, dx_t), (dy, dy_t))
SECOND = ((dxx, dxx), (dyy, dyy), (dxy, dxy_t))


# The same five filters as stencils, `(D p)_j = sum_a taps[a] p_{j + a}`, offsets (row, col).
TAPS = (
    {(0, 0): -1.0, (0, 1): 1.0},  # dx
    {(0, 0): -1.0, (1, 0): 1.0},  # dy
    {(0, -1): 1.0, (0, 0): -2.0, (0, 1): 1.0},  # dxx
    {(-1, 0): 1.0, (0, 0): -2.0, (1, 0): 1.0},  # dyy
    {(0, 0): 1.0, (0, 1): -1.0, (1, 0): -1.0, (1, 1): 1.0},  # dxy
)


def weighted_stencil(weight_maps, taps=TAPS) -> dict[tuple[int, int], Array]:
    """Coefficients of `sum_d D_d^T diag(W_d) D_d` as one stencil: `{offset: map}`.

    `(D^T W D p)_i = sum_{a, b} f_a f_b W_{i-a} p_{i-a+b}`, so offset `o = b - a` gets
    `f_a f_b W` shifted by `a`. Applying the 13-point stencil (`apply_stencil`) costs half of
    applying the five filters and their adjoints one by one (docs/calibration.md#implementation-choices),
    and the maps are built once per IRLS round, not once per CG step.
    `weight_maps` may hold scalars (then so do the coefficients).
    """
    coeffs: dict[tuple[int, int], Array] = {}
    for f, w in zip(taps, weight_maps):
        for a, fa in f.items():
            shifted = jnp.roll(w, a, axis=(0, 1)) if jnp.ndim(w) else w
            for b, fb in f.items():
                o = (b[0] - a[0], b[1] - a[1])
                coeffs[o] = coeffs.get(o, 0.0) + fa * fb * shifted
    return coeffs


def apply_stencil(p: Float[Array, "H W"], coeffs: dict) -> Float[Array, "H W"]:
    """`out_i = sum_o coeffs[o]_i p_{i + o}`, circular (one wrap-pad, then static slices)."""
    r = max(max(abs(o[0]), abs(o[1])) for o in coeffs)
    big = jnp.pad(p, r, mode="wrap")
    h, w = p.shape
    out = jnp.zeros_like(p)
    for (dy, dx), c in coeffs.items():
        out = out + c * big[r + dy : r + dy + h, r + dx : r + dx + w]
    return out


def rfft_weights(shape: tuple[int, int]) -> Float[Array, "H W//2+1"]:
    """Weights that make `sum(w * Re(conj(U) V))` over a real-FFT half spectrum equal
    `H W <u, v>` for real `u, v` (Parseval): 1 on the columns without a mirror, 2 elsewhere.
    A numpy-built literal (see `_fft`: XLA would otherwise constant-fold it, slowly)."""
    n = shape[1] // 2 + 1
    w = np.full((n,), 2.0, np.float32)
    w[0] = 1.0
    if shape[1] % 2 == 0:
        w[-1] = 1.0
    return jnp.asarray(np.broadcast_to(w, (shape[0], n)).copy())


def pcg_fourier(apply_a, b, x0, inv_precond, weights, iterations: int):
    """Preconditioned CG on `A x = b` with every vector held as its real-FFT half spectrum.

    `apply_a` maps a spectrum to a spectrum; `inv_precond` is a real positive diagonal (in the
    Fourier domain) approximating `A^-1`, e.g. `1 / (|H|^2 + lam |D|^2)`, the exact inverse of
    `A` when there is no frame mask and the weights are constant. Holding vectors as spectra
    makes that preconditioner free (no extra FFT per iteration), and an operator that is itself
    a Fourier multiplier plus one masked blur costs one FFT pair per step.
    A fixed iteration count, not a tolerance: the cost is then the same on every frame, and
    warm-started solves need only improve on the previous one. A solved system stays put
    (divisions guarded, and no step once the residual is at round-off).
    """

    def vdot(u, v):
        return jnp.sum(weights * (u.real * v.real + u.imag * v.imag))

    # Stop (freeze) once the preconditioned residual is at float32 round-off relative to b:
    # past that point the residual is dominated by components `A` cannot see (the half
    # spectrum's redundant, anti-Hermitian parts), `p^T A p` collapses and a further step
    # would blow up (seen with a delta kernel, where one step solves the system).
    inv_precond = inv_precond.astype(b.dtype)  # real diagonal, applied to complex spectra
    floor = 1e-12 * vdot(b, inv_precond * b)
    r = b - apply_a(x0)
    z = inv_precond * r
    state = (x0, r, z, vdot(r, z))

    def body(_, state):
        x, r, p, rz = state
        ap = apply_a(p)
        pap = vdot(p, ap)
        go = (pap > 0) & (rz > floor)
        a = jnp.where(go, rz / jnp.where(go, pap, 1.0), 0.0)
        a = a.astype(p.dtype)
        x = x + a * p
        r = r - a * ap
        z = inv_precond * r
        rz_new = vdot(r, z)
        beta = jnp.where(go, rz_new / jnp.where(go, rz, 1.0), 0.0)
        return x, r, z + beta.astype(p.dtype) * p, rz_new

    return jax.lax.fori_loop(0, iterations, body, state)[0]
