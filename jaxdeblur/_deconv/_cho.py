"""Cho, Wang and Lee (ICCV 2011), "Handling outliers in non-blind image deconvolution".

Re-implemented from the algorithm as the paper describes it (docs/algorithms.md#5-non-blind-deconvolution-32-jaxdeblur_deconv):

- Data model: an observed pixel `b` is an inlier, `b ~ N((k * l), sigma^2)`, with prior
  probability `1 - outlier_prob`, or an outlier with uniform density on `[0, 1]`. A pixel whose
  predicted blurred value `k * l` lies outside `[0, 1]` cannot be an inlier (the sensor clips
  there): saturated highlights drop out of the data term instead of ringing.
- Prior: hyper-Laplacian `|D l|^alpha` on the first (dx, dy) and second (dxx, dyy, dxy)
  derivatives, the second with relative weight `second_order_weight`, minimised by iteratively
  reweighted least squares with weights `w0 * max(|D l|, irls_floor)^(alpha - 2)`.
- EM: one Gaussian-prior solve, then `outer_iterations` rounds of E-step (per-pixel inlier
  probability from the residual), IRLS weights, and an M-step: the weighted least-squares problem
  `sum_x w_x (b - k * l)_x^2 + lam sum_d rho_d sum_x W_d,x (D_d l)_x^2`, solved by
  `cg_iterations` warm-started conjugate-gradient steps with FFT convolutions. As in the
  paper's implementation, the data term carries no `1 / sigma^2`: `lam` sets the balance.
- Boundary: the latent image is the enlarged grid of `_fft.py`; pixels outside the frame have
  data weight 0.
- Event edge prior (optional, not in the paper): with an edge map `E` in `[0, 1]` (where the
  events place the sharp frame's edges, `_edges.event_edge_map`) and strength `edge_prior` =
  `beta`, every prior weight map is multiplied by `(1 + beta)^(1 - 2 E)`: up to `1 + beta`
  times weaker where the events mark an edge, as much stronger where none fired
  (docs/algorithms.md#event-edge-prior).
- Uncertain kernel (optional, not in the paper): with equally likely draws `K_s` of the kernel,
  the M-step's data term is the expected misfit `E_s sum (K_s l - b)^2`: the mean kernel blurs,
  and the draws' spectral variance `E|K - E K|^2` times `|L|^2` is added
  (docs/algorithms.md#do-no-harm).
- Flat-region prior (optional, not in Cho's paper; Shan, Jia and Agarwala, SIGGRAPH 2008): where
  the blurred frame is flat over a kernel-sized window (local standard deviation below
  `flat_threshold`), the latent's first derivatives are pulled towards the blurred frame's with
  weight `flat_prior`: a smooth region of the blur is smooth in the sharp frame too, so the
  ripples a kernel error or a strong edge leaves there are suppressed, and textured regions,
  where the blur is not flat, are left to the plain prior (docs/algorithms.md#flat-region-prior).
"""

import dataclasses
from collections.abc import Callable
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Complex, Float

from .._errors import InputError
from . import _fft, _linalg, _noise
from ._config import as_optional_scalar, as_scalar
from ._method import AbstractDeconvolver


class Cho(AbstractDeconvolver):
    """Cho, Wang and Lee's outlier-robust deconvolution: `deconvolve(..., method=Cho(...))`.

    Attributes:
        lam: prior weight (data weight 1); `None` sets it from the frame's noise level by the
            rule in `_noise.py` (docs/calibration.md#noise-adaptive-regularisation). The paper uses 0.003 to 0.01.
        sigma: inlier noise standard deviation, intensity units (`[0, 1]` scale); `None` sets
            it from the noise level (never below the paper's 5/255).
        outlier_prob: prior probability of an outlier pixel (paper: 0.1).
        alpha: hyper-Laplacian exponent (paper: 0.8).
        second_order_weight: weight of the dxx, dyy, dxy terms relative to dx, dy (0.25).
        w0: IRLS weight scale (0.1).
        irls_floor: `|D l|` floor in the IRLS weights, intensity units (0.01).
        outer_iterations: EM rounds after the Gaussian-prior solve (static; paper: 15).
        cg_iterations: preconditioned CG steps per M-step (static; paper: 25 plain CG).
        init_cg_iterations: steps of the initial Gaussian-prior solve (static).
        outliers: `False` turns the inlier/outlier model off (every frame pixel weight 1): the
            same solver without outlier handling, for comparison (static).
        edge_prior: strength `beta >= 0` of the event edge prior (0 = the paper's prior).
        edges: `[h, w]` float32 edge map in `[0, 1]` of the frame, or `None` (no edge prior);
            per-frame data, set by `deconvolve(..., edges=...)` (the pipeline computes it
            from the events when `edge_prior > 0`).
        kernel_samples: `[s, k, k]` float32 equally likely draws of an uncertain kernel, or
            `None` (the kernel is exact); per-frame data, set by `deconvolve(...,
            kernel_samples=...)`: the data term is then their expected misfit.
        flat_prior: weight `>= 0` of the flat-region prior, per unit of the data term's pixel
            weight, or `None` (off: the paper's prior alone, and the program without the term).
            With `edges` set, pixels where events fired are not flat (weight times `1 - E`).
        flat_threshold: local standard deviation of the blurred frame, intensity units, below
            which a pixel counts as flat (the prior's weight ramps from full at the threshold
            to none at twice it); `None` sets it from the noise level (`_noise.flat_threshold`).

    The default iteration counts (10 x 15 + 10 preconditioned CG steps) trade a fraction of a
    dB to under 2 dB for about half the paper's time (docs/calibration.md#cho-iteration-counts).
    `Cho.paper()` gives the paper's settings, `Cho.fast()` fewer iterations for large frames.

    `ChoConfig` is the same class under its compatibility name (`method="cho",
    config=ChoConfig(...)`).
    """

    name: ClassVar[str] = "cho"
    lam: Float[Array, ""] | None = eqx.field(default=None, converter=as_optional_scalar)
    sigma: Float[Array, ""] | None = eqx.field(default=None, converter=as_optional_scalar)
    outlier_prob: Float[Array, ""] = eqx.field(default=0.1, converter=as_scalar)
    alpha: Float[Array, ""] = eqx.field(default=0.8, converter=as_scalar)
    second_order_weight: Float[Array, ""] = eqx.field(default=0.25, converter=as_scalar)
    w0: Float[Array, ""] = eqx.field(default=0.1, converter=as_scalar)
    irls_floor: Float[Array, ""] = eqx.field(default=0.01, converter=as_scalar)
    outer_iterations: int = eqx.field(default=10, static=True)
    cg_iterations: int = eqx.field(default=15, static=True)
    init_cg_iterations: int = eqx.field(default=10, static=True)
    outliers: bool = eqx.field(default=True, static=True)
    edge_prior: Float[Array, ""] = eqx.field(default=0.0, converter=as_scalar)
    edges: Float[Array, "h w"] | None = None
    kernel_samples: Float[Array, "s k k"] | None = None
    flat_prior: Float[Array, ""] | None = eqx.field(default=None, converter=as_optional_scalar)
    flat_threshold: Float[Array, ""] | None = eqx.field(default=None, converter=as_optional_scalar)

    def __check_init__(self):
        # Host values only (a traced field, e.g. under the caller's vmap, is not checked).
        for name, value, strict in (("flat_prior", self.flat_prior, False), ("flat_threshold", self.flat_threshold, True)):
            if isinstance(value, np.ndarray):
                bad = ~np.isfinite(value) | (value <= 0.0 if strict else value < 0.0)
                if np.any(bad):
                    need = "finite and > 0" if strict else "finite and >= 0"
                    raise InputError(f"Cho: {name} must be {need}, got {value}")

    @classmethod
    def fast(cls) -> "Cho":
        """6 x 12 + 8 CG steps, noise-adaptive: half the default's work
        (docs/calibration.md#cho-iteration-counts)."""
        return cls(outer_iterations=6, cg_iterations=12, init_cg_iterations=8)

    @classmethod
    def paper(cls, lam: float = 0.003) -> "Cho":
        """The paper's settings: sigma 5/255, `lam` (0.003 to 0.01), 15 x 25 CG iterations."""
        return cls(lam=lam, sigma=5.0 / 255.0, outer_iterations=15, cg_iterations=25,
                   init_cg_iterations=25)

    def resolve(self, noise: Callable[[], float]) -> "Cho":
        """`lam`, `sigma` and `flat_threshold` left `None` set from the frame's noise
        (`_noise.CHO_LAM`, `_noise.cho_sigma`, `_noise.flat_threshold`)."""
        needs_threshold = self.flat_prior is not None and self.flat_threshold is None
        if self.lam is not None and self.sigma is not None and not needs_threshold:
            return self
        n = noise()
        values = {}
        if self.lam is None:
            values["lam"] = _noise.loglinear(n, _noise.CHO_LAM)
        if self.sigma is None:
            values["sigma"] = _noise.cho_sigma(n)
        if needs_threshold:
            values["flat_threshold"] = _noise.flat_threshold(n)
        return dataclasses.replace(self, **values)

    def solve(self, image: Float[Array, "h w"], kernel: Float[Array, "k k"]) -> Float[Array, "h w"]:
        return cho(image, kernel, self)


ChoConfig = Cho  # the compatibility name (`deconvolve(..., method="cho", config=ChoConfig())`)


def inlier_weights(
    y: Float[Array, "H W"],
    predicted: Float[Array, "H W"],
    mask: Float[Array, "H W"],
    sigma: Float[Array, ""],
    outlier_prob: Float[Array, ""],
) -> Float[Array, "H W"]:
    """E-step: posterior inlier probability of each frame pixel (0 off the frame).

    `P(inlier | b) = (1 - p) N(b; k*l, sigma) / ((1 - p) N(b; k*l, sigma) + p * 1)`, the outlier
    density being uniform on `[0, 1]`; and 0 where `k*l` is outside `[0, 1]` (saturation).
    """
    r = y - predicted
    gauss = jnp.exp(-0.5 * (r / sigma) ** 2) / (jnp.sqrt(2.0 * jnp.pi) * sigma)
    inl = (1.0 - outlier_prob) * gauss
    w = inl / (inl + outlier_prob)
    in_range = (predicted >= 0.0) & (predicted <= 1.0)
    return jnp.where(in_range, w, 0.0) * mask


def _prior_terms(x, cfg: Cho, gaussian: bool, scale=1.0):
    """(filter, adjoint, weight map) for each derivative filter at the current latent `x`,
    every map times `scale` (the edge prior's `[H, W]` map, or 1)."""
    terms = []
    for order, filters in ((0, _linalg.FIRST), (1, _linalg.SECOND)):
        rho = 1.0 if order == 0 else cfg.second_order_weight
        for d, d_t in filters:
            if gaussian:
                wmap = cfg.w0 * rho
            else:
                # exp/log rather than `**`: faster on CPU, same values
                # (docs/calibration.md#implementation-choices).
                log_mag = jnp.log(jnp.maximum(jnp.abs(d(x)), cfg.irls_floor))
                wmap = rho * cfg.w0 * jnp.exp((cfg.alpha - 2.0) * log_mag)
            terms.append((d, d_t, wmap * scale))
    return terms


def edge_scale(edges: Float[Array, "h w"], beta: Float[Array, ""], geom: _fft.Geometry) -> Float[Array, "H W"]:
    """The edge prior's factor on the prior weights, `(1 + beta)^(1 - 2 E)`, on the latent grid:
    the frame's nearest pixel's on the unknown band (so a constant map scales `lam` exactly)."""
    factor = jnp.exp((1.0 - 2.0 * jnp.clip(edges, 0.0, 1.0)) * jnp.log1p(beta))
    (big_h, big_w), (h, w), c = geom.latent, geom.frame, geom.offset
    return jnp.pad(factor, ((c, big_h - h - c), (c, big_w - w - c)), mode="edge")


class UniformBlur(NamedTuple):
    """One kernel for the whole latent grid (its OTF): the blur operator of `em_solve`.

    With `variance` (`E|K - E K|^2` over draws of an uncertain kernel, `otf` their mean
    `E K`), the M-step's data term is the expected misfit `E sum (K x - b)^2`: the mean kernel's
    misfit plus `variance |X|^2`, a Tikhonov term exactly where the draws disagree."""

    otf: Complex[Array, "H W//2+1"]
    variance: Float[Array, "H W//2+1"] | None = None

    def forward(self, p: Float[Array, "H W"], pf: Complex[Array, "H W//2+1"]) -> Float[Array, "H W"]:
        """The blurred latent `k * p` (given `p` and its spectrum `pf`)."""
        return jnp.fft.irfft2(self.otf * pf, s=p.shape)

    def blur(self, x: Float[Array, "H W"]) -> Float[Array, "H W"]:
        """`k * x` (the E-step's prediction)."""
        return _fft.blur(x, self.otf)

    def adjoint_spectrum(self, r: Float[Array, "H W"]) -> Complex[Array, "H W//2+1"]:
        """The spectrum of the adjoint blur of `r`."""
        return jnp.conj(self.otf) * jnp.fft.rfft2(r)

    def power(self) -> Float[Array, "H W//2+1"]:
        """`|H|^2`, the preconditioner's data part."""
        return jnp.abs(self.otf) ** 2


def _m_step(b, data_w, op, xf0, prior, powers, weights, iterations, shape):
    """Weighted least squares for the latent grid: warm-started preconditioned CG.

    `b`: spectrum of the right-hand side (`k^T (data_w * y)`, plus the flat-region prior's
    part); `xf0`: spectrum of the previous latent; `op` the blur (`UniformBlur`, or a kernel
    field's); `prior`: per derivative filter, the weight map `W_d` of its squared response
    (`lam` included) and its mean. The preconditioner is the circulant approximation with every
    weight map replaced by its mean, `1 / (mean(W) |H|^2 + sum_d mean(W_d) |D_d|^2)`; exact for the
    Gaussian-prior solve of one kernel up to the frame mask, and held in the Fourier domain it
    costs no FFT.
    """
    approx = jnp.mean(data_w) * op.power()
    for (_, mean), power in zip(prior, powers):
        approx = approx + mean * power
    # An uncertain kernel's expected misfit: `variance |X|^2` over the frame's pixels, the
    # data weights replaced by their mean as in the preconditioner.
    variance = getattr(op, "variance", None)
    spread = None if variance is None else jnp.mean(data_w) * variance
    if spread is not None:
        approx = approx + spread
    inv_precond = 1.0 / jnp.maximum(approx, 1e-12)
    stencil = _linalg.weighted_stencil([wmap for wmap, _ in prior])

    def apply_a(pf):
        p = jnp.fft.irfft2(pf, s=shape)
        blurred = op.forward(p, pf)
        prior = _linalg.apply_stencil(p, stencil)
        out = op.adjoint_spectrum(data_w * blurred) + jnp.fft.rfft2(prior)
        return out if spread is None else out + spread.astype(pf.dtype) * pf

    return _linalg.pcg_fourier(apply_a, b, xf0, inv_precond, weights, iterations)


def cho_latent(
    y: Float[Array, "h w"], kernel: Float[Array, "k k"], cfg: Cho
) -> Float[Array, "H W"]:
    """The enlarged latent grid (unclipped) for one channel; `cfg.lam`, `cfg.sigma` resolved.
    With `cfg.kernel_samples` the blur is their mean and their OTF variance joins the data term."""
    geom, otf, mask = _fft.problem(y, kernel)
    op = UniformBlur(otf) if cfg.kernel_samples is None else uncertain_blur(cfg.kernel_samples, geom.latent)
    return em_solve(y, geom, mask, op, cfg, support_radius(kernel))


def uncertain_blur(samples: Float[Array, "s k k"], latent: tuple[int, int]) -> UniformBlur:
    """The blur of equally likely kernel draws on the `latent` grid: their mean OTF `E K` and
    its variance `E|K - E K|^2` (zero for identical draws: plain Cho's problem)."""
    otfs = jax.vmap(lambda k: _fft.psf_to_otf(k, latent))(samples)
    mean = jnp.mean(otfs, axis=0)
    return UniformBlur(mean, jnp.mean(jnp.abs(otfs - mean) ** 2, axis=0))


def support_radius(kernels: Float[Array, "*r k k"]) -> Array:
    """Half-width (px, int32 scalar) of the square about the centre that holds every tap of
    `kernels` above 1 % of its kernel's peak (the largest over a stack of kernels)."""
    k = kernels.reshape(-1, *kernels.shape[-2:])
    c = k.shape[-1] // 2
    dist = np.maximum(*np.abs(np.indices(k.shape[-2:]) - c))  # Chebyshev distance to the centre
    on = k > 0.01 * jnp.max(k, axis=(1, 2), keepdims=True)
    return jnp.max(jnp.where(on, jnp.asarray(dist, jnp.int32), 0))


def local_std(y: Float[Array, "h w"], radius: Array, max_radius: int) -> Float[Array, "h w"]:
    """Standard deviation of `y` over the `(2 radius + 1)`-square window around each pixel
    (`radius <= max_radius`, traced), the window cut to the frame at its border: box sums read
    from a summed-area table at offsets `+-radius`."""
    h, w = y.shape
    radius = jnp.clip(radius, 0, max_radius)
    hi_r, lo_r = jnp.arange(h) + max_radius + radius + 1, jnp.arange(h) + max_radius - radius
    hi_c, lo_c = jnp.arange(w) + max_radius + radius + 1, jnp.arange(w) + max_radius - radius

    def box_sum(a):
        table = jnp.cumsum(jnp.cumsum(jnp.pad(a, max_radius), axis=0), axis=1)
        table = jnp.pad(table, ((1, 0), (1, 0)))  # table[i, j] = sum of the padded a[:i, :j]
        rows_hi, rows_lo = table[hi_r], table[lo_r]
        return rows_hi[:, hi_c] - rows_lo[:, hi_c] - rows_hi[:, lo_c] + rows_lo[:, lo_c]

    count = box_sum(jnp.ones_like(y))
    # Deviations from the frame mean keep the float32 table's sums small (less cancellation).
    d = y - jnp.mean(y)
    mean = box_sum(d) / count
    return jnp.sqrt(jnp.maximum(box_sum(d * d) / count - mean * mean, 0.0))


def flat_region_term(y: Float[Array, "h w"], geom: _fft.Geometry, radius: Array,
                     weight: Float[Array, ""], threshold: Float[Array, ""] | None,
                     edges: Float[Array, "h w"] | None = None):
    """The flat-region prior `weight sum_d Omega_d (D_d l - D_d y)^2` over the first
    derivatives `d = x, y`, as `(maps, rhs)`: the five filters' extra weight maps on the latent
    grid (`weight Omega_d` for `dx`, `dy`; 0 for the second derivatives) and the spectrum of
    its right-hand side `sum_d D_d^T (weight Omega_d D_d y)`. `Omega` is 1 where the frame's
    local standard deviation over the `(2 radius + 1)`-square window (the kernel's support) is
    at most `threshold`, falling to 0 at twice it (`None`: the threshold of a noiseless frame),
    times `1 - E` with an event edge map `edges` (where events fired the frame is not flat);
    `Omega_d` also needs both pixels of the difference on the frame."""
    if threshold is None:
        threshold = _noise.flat_threshold(0.0)
    std = local_std(y, radius, geom.ksize // 2)
    omega = jnp.clip(2.0 - std / jnp.maximum(threshold, 1e-6), 0.0, 1.0)
    if edges is not None:
        omega = omega * (1.0 - jnp.clip(edges, 0.0, 1.0))
    omega = _fft.embed(omega, geom)
    inside = _fft.embed(jnp.ones_like(y), geom)
    y_lat = _fft.embed(y, geom)
    maps, rhs = [], jnp.zeros_like(y_lat)
    for (d, d_t), axis in zip(_linalg.FIRST, (1, 0)):  # dx differences along columns, dy rows
        m = weight * omega * jnp.roll(inside, -1, axis=axis)
        maps.append(m)
        rhs = rhs + d_t(m * d(y_lat))
    return (*maps, *(0.0,) * len(_linalg.SECOND)), jnp.fft.rfft2(rhs)


def em_solve(y: Float[Array, "h w"], geom: _fft.Geometry, mask: Float[Array, "H W"], op,
             cfg: Cho, kernel_radius: Array) -> Float[Array, "H W"]:
    """Cho's EM on the latent grid of `geom` for the blur operator `op` (`forward(p, pf)`,
    `blur(x)`, `adjoint_spectrum(r)`, `power()`): the Gaussian-prior start, then
    `outer_iterations` rounds of E-step, IRLS weights and M-step. `kernel_radius`
    (`support_radius`) sizes the flat-region prior's window."""
    shape = geom.latent
    y_lat = _fft.embed(y, geom)
    powers = _fft.filter_power(shape)
    weights = _linalg.rfft_weights(shape)
    lam = cfg.lam
    flat_maps, flat_rhs = (0.0,) * len(powers), 0.0
    if cfg.flat_prior is not None:
        flat_maps, flat_rhs = flat_region_term(y, geom, kernel_radius, cfg.flat_prior,
                                               cfg.flat_threshold, cfg.edges)

    def solve(x, data_w, terms, iterations):
        b = op.adjoint_spectrum(data_w * y_lat) + flat_rhs
        prior = [(lam * wmap + f, lam * jnp.mean(wmap) + jnp.mean(f)) for (_, _, wmap), f in zip(terms, flat_maps)]
        xf = _m_step(b, data_w, op, jnp.fft.rfft2(x), prior, powers, weights, iterations, shape)
        return jnp.fft.irfft2(xf, s=shape)

    scale = 1.0 if cfg.edges is None else edge_scale(cfg.edges, cfg.edge_prior, geom)
    x = _fft.periodic_fill(y, geom)
    x = solve(x, mask, _prior_terms(x, cfg, True, scale), cfg.init_cg_iterations)

    def outer(_, x):
        if cfg.outliers:
            w = inlier_weights(y_lat, op.blur(x), mask, cfg.sigma, cfg.outlier_prob)
        else:
            w = mask
        return solve(x, w, _prior_terms(x, cfg, False, scale), cfg.cg_iterations)

    return jax.lax.fori_loop(0, cfg.outer_iterations, outer, x)


def cho(y: Float[Array, "h w"], kernel: Float[Array, "k k"], cfg: Cho) -> Float[Array, "h w"]:
    """Deconvolved frame of one channel, clipped to `[0, 1]`."""
    geom = _fft.geometry(y.shape, kernel.shape[0])
    return jnp.clip(_fft.crop(cho_latent(y, kernel, cfg), geom), 0.0, 1.0)
