"""Synthetic blurred frames, sharp references and events (ESIM-style), with exact ground truth.

A sensor-sized crop window moves over a larger source image (the paper's section 4.1.1). The
window centre follows a path `c(s)`, `s = (t - t_begin) / exposure` the normalised exposure
time; the scene content on the sensor therefore moves by `d(t) = -(c(t) - c(t_mid))` px
(docs/contract.md displacement trajectory, `d(t_mid) = 0`).

Rendering (`render=`, `Renderer`) models the camera. "bandlimited" treats the source as a
piecewise-constant scene (one box per source pixel) seen through a Gaussian optical PSF
(`optical_blur` px) by pixels that integrate their area, and samples that band-limited image
exactly at each sub-pixel position (separable weights `T * G`, `pixel_weights`): a sub-pixel
shift changes the position of fine texture, not its contrast. "bilinear" (the default, with
no optics: `RENDER`, `OPTICAL_BLUR`) is exact bilinear translation (numpy, not
`cv2.remap`/`warpAffine`, whose weights are quantised to 1/32 px), optionally of a
Gaussian-smoothed source: a phase-dependent low-pass, so fine texture flickers at its pixel
rate as it moves and the events record the flicker. (Bilinear without optics is itself the
exact area integral of the piecewise-constant scene by the pixels: the flicker is the aliasing
of that scene's pixel-scale edges, which a camera's optics would remove.)

The crop is pixel-aligned at mid-exposure, so the sharp frame is the camera's image of an exact
crop of the source. The blurred frame is the trapezoid rule over the sub-frames of the exposure
and the ground-truth kernel splats the same `d(t_k)` and weights bilinearly. With "bilinear",
every sub-frame is the sharp frame convolved with its 2x2 bilinear kernel, so the docs/contract.md blur
model `blurred = convolve2d(sharp, kernel, "same")` holds to float rounding away from the
border. With "bandlimited" it holds to the precision of that bilinear splat for a band-limited
image (docs/calibration.md#render-and-optical_blur).

Events follow ESIM (Rebecq et al. 2018): per pixel `L = log(I + eps)` with `eps = 1e-3` on
`[0, 1]` intensities, a reference level per pixel initialised at the first sub-frame, and, for
the linearly interpolated `L` between consecutive sub-frames, every crossing of the levels
`ref + j C+` (rising) or `ref - j C-` (falling), at its linearly interpolated time; the
reference moves by one threshold per crossing.

Optionally (`photoreceptor_hz`) the pixel is band-limited, as a DVS pixel is: `L` first passes
a first-order low-pass whose cut-off is `photoreceptor_hz` for a white pixel and falls with the
intensity `I` of the sub-frame, `f = photoreceptor_hz (255 I + 20) / 275` (v2e's law, Hu et al.
2021, which eventcv also follows), updated exactly between sub-frames (`1 - exp(-2 pi f dt)`)
(docs/algorithms.md#pixel-lag).
"""

import dataclasses
import json
import math
import pathlib
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from ._aps import ApsNoise, describe_frame_noise, frame_noise_model
from ._errors import InputError
from ._image import luminance
from ._events import Events

#: Offset inside the log, on `[0, 1]` intensities (ESIM's default `log_eps`).
LOG_EPS = 1e-3
#: Firing rate of each hot pixel, Hz (a DAVIS hot pixel fires continuously, of the order of kHz).
HOT_PIXEL_RATE = 1000.0
#: Smallest contrast threshold after mismatch (ESIM's `minimum_contrast_threshold`).
MIN_THRESHOLD = 0.01
#: Camera models of `simulate(render=...)` (see `Renderer`).
RENDERS = ("bandlimited", "bilinear")
#: Default camera: bilinear without optics, the exact blur model (other modules' tests pin its
#: numbers); benchmarks use `render="bandlimited", optical_blur=0.5`, the physically right
#: camera (docs/calibration.md#render-and-optical_blur).
RENDER = "bilinear"
#: Default optical PSF of the default camera, Gaussian sigma in px (0 = none).
OPTICAL_BLUR = 0.0

_SAMPLE_NAMES = (
    "camera", "astronaut", "coffee", "chelsea", "rocket", "brick", "grass", "gravel", "moon",
    "text", "page", "cat", "immunohistochemistry", "hubble_deep_field", "retina", "colorwheel",
    "logo", "horse", "checkerboard",
)
BUILTIN_PATTERNS = ("circle", "wave", "spiral", "line")
# Line direction: 30 degrees below the x axis (image coordinates), so both components move.
_LINE_ANGLE = math.radians(30.0)
# Wave: unit drift along x plus a sinusoid across (along y) of this relative amplitude, one period.
_WAVE_AMPLITUDE = 0.15


# ----------------------------------------------------------------------------------- paths


def unit_shape(pattern: str, s: np.ndarray, span: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Built-in path shape and its derivative, before scaling.

    Args:
        pattern: one of `BUILTIN_PATTERNS`.
        s: `[...]` normalised exposure time (0 at `t_begin`, 1 at `t_end`; outside is margin).
        span: length in `s` of the simulated exposures (1 for one frame; a sequence's first
            exposure start to last exposure end). Only the spiral uses it: its radius grows
            0.5 -> 1.5 over `span` while it keeps one turn per exposure, so a long sequence
            does not spiral out (circle, wave and line repeat per exposure unchanged).

    Returns:
        `(pos, dpos)`: `[..., 2]` window centre (x, y) in arbitrary units and `d pos / d s`.
    """
    s = np.asarray(s, dtype=np.float64)
    if pattern == "circle":
        # Three quarters of a turn: the kernel is a curved, open path.
        w = 1.5 * np.pi
        th = w * s
        pos = np.stack([np.cos(th), np.sin(th)], -1)
        dpos = np.stack([-w * np.sin(th), w * np.cos(th)], -1)
    elif pattern == "wave":
        w = 2.0 * np.pi
        pos = np.stack([s, _WAVE_AMPLITUDE * np.sin(w * s)], -1)
        dpos = np.stack([np.ones_like(s), _WAVE_AMPLITUDE * w * np.cos(w * s)], -1)
    elif pattern == "spiral":
        # One turn while the radius grows 0.5 -> 1.5 (linear in s, smooth into the margins).
        w = 2.0 * np.pi
        r = 0.5 + s / span
        th = w * s
        c, sn = np.cos(th), np.sin(th)
        pos = np.stack([r * c, r * sn], -1)
        dpos = np.stack([c / span - w * r * sn, sn / span + w * r * c], -1)
    elif pattern == "line":
        u = np.array([math.cos(_LINE_ANGLE), math.sin(_LINE_ANGLE)])
        pos = s[..., None] * u
        dpos = np.broadcast_to(u, pos.shape).copy()
    else:  # pragma: no cover - validated by the caller
        raise AssertionError(pattern)
    return pos, dpos


class _Path:
    """Window-centre path `c(s)` in source px, with `dc/ds`; built-in or user callable."""

    def __init__(self, pattern, blur_length: float, starts=(0.0,), span: float = 1.0):
        # `starts`: exposure starts in `s` (one exposure per unit of `s`); the built-ins are
        # scaled so that the mean path length per exposure is `blur_length`.
        self.span = float(span)
        if callable(pattern):
            self.fn = pattern
            self.name = getattr(pattern, "__name__", "callable")
            self.scale = 1.0
            self.builtin = False
        else:
            if pattern not in BUILTIN_PATTERNS:
                raise InputError(
                    f"simulate: unknown pattern {pattern!r}; use one of "
                    f"{', '.join(BUILTIN_PATTERNS)} or a callable f(s) -> (cx, cy)"
                )
            self.fn = None
            self.name = pattern
            self.builtin = True
            # Path length over the exposure, numerically (smooth curves: error ~1e-9).
            lengths = []
            for a in starts:
                s = a + np.linspace(0.0, 1.0, 20001)
                pos, _ = unit_shape(pattern, s, self.span)
                lengths.append(float(np.sum(np.hypot(*np.diff(pos, axis=0).T))))
            self.scale = blur_length / float(np.mean(lengths))
        self.offset = np.zeros(2)  # placement in the source (built-ins), px

    def pos(self, s) -> np.ndarray:
        """`[..., 2]` window centre (x, y) in source px at normalised times `s`."""
        s = np.asarray(s, dtype=np.float64)
        if self.builtin:
            return self.scale * unit_shape(self.name, s, self.span)[0] + self.offset
        cx, cy = self.fn(s)
        cx, cy = np.broadcast_arrays(np.asarray(cx, np.float64), np.asarray(cy, np.float64))
        out = np.stack([cx, cy], -1)
        if out.shape != s.shape + (2,) or not np.all(np.isfinite(out)):
            raise InputError(
                "simulate: the pattern callable must map s of shape S to finite (cx, cy) "
                f"arrays of shape S; got {out.shape} for S = {s.shape}"
            )
        return out

    def dpos(self, s) -> np.ndarray:
        """`[..., 2]` derivative `dc/ds`, px per unit `s` (analytic, or central difference)."""
        s = np.asarray(s, dtype=np.float64)
        if self.builtin:
            return self.scale * unit_shape(self.name, s, self.span)[1]
        h = 1e-4  # truncation ~h^2 f'''/6: below 1e-6 relative for smooth px-scale paths
        return (self.pos(s + h) - self.pos(s - h)) / (2.0 * h)


# ---------------------------------------------------------------------------------- source


def load_source(image) -> tuple[np.ndarray, str]:
    """The source as float64 in [0, 1], `[H, W]` or `[H, W, 3]`, and a description."""
    if isinstance(image, str):
        if image not in _SAMPLE_NAMES:
            raise InputError(
                f"simulate: unknown sample image {image!r}; use an array or one of "
                f"{', '.join(_SAMPLE_NAMES)}"
            )
        import skimage.data

        arr = np.asarray(getattr(skimage.data, image)())
        desc = image
    else:
        arr = np.asarray(image)
        desc = f"array{list(arr.shape)}"
    if arr.ndim == 3 and arr.shape[2] == 4:
        arr = arr[..., :3]  # drop alpha
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)):
        raise InputError(f"simulate: source image must be [H, W] or [H, W, 3], got {arr.shape}")
    if arr.dtype == np.bool_:
        out = arr.astype(np.float64)
    elif arr.dtype == np.uint8:
        out = arr / 255.0
    elif arr.dtype == np.uint16:
        out = arr / 65535.0
    elif arr.dtype.kind == "f":
        out = arr.astype(np.float64)
        if not np.all(np.isfinite(out)) or out.min() < 0.0 or out.max() > 1.0:
            raise InputError("simulate: float source image must be finite and in [0, 1]")
    else:
        raise InputError(f"simulate: source image dtype {arr.dtype} is not supported")
    return np.ascontiguousarray(out), desc


def _render(src: np.ndarray, tl: np.ndarray, h: int, w: int) -> np.ndarray:
    """Exact bilinear crop: `out[y, x] = src(tl_y + y, tl_x + x)` for a float top-left `tl`.

    Args:
        src: `[H, W]` or `[H, W, C]` source.
        tl: `(x, y)` top-left of the crop in source px (float; pixel centres at integers).

    Returns:
        `[h, w]` (or `[h, w, C]`) float64.
    """
    ix, iy = int(math.floor(tl[0])), int(math.floor(tl[1]))
    fx, fy = float(tl[0] - ix), float(tl[1] - iy)
    a = src[iy : iy + h + 1, ix : ix + w + 1]
    top = (1.0 - fx) * a[:h, :w] + fx * a[:h, 1:]
    bottom = (1.0 - fx) * a[1:, :w] + fx * a[1:, 1:]
    return (1.0 - fy) * top + fy * bottom


def pixel_weights(frac: float, sigma: float, reach: int) -> np.ndarray:
    """Weights of source columns `m = -reach .. reach + 1` for a sample at `frac` in [0, 1).

    The camera model of `render="bandlimited"`: the source is a piecewise-constant scene (one
    box per source pixel), imaged through a Gaussian optical PSF of `sigma` px, and each sensor
    pixel integrates its own box. Box (source) * Gaussian * box (sensor) is the triangle
    `T(u) = max(0, 1 - |u|)` convolved with the Gaussian, so a sensor sample at source
    position `u` is `sum_j src_j k(u - j)` with `k = T * G_sigma` (with `sigma = 0` this is
    bilinear interpolation). `k` in closed form: `T` is the second difference of the ramp
    `max(u, 0)`, and the ramp convolved with `G_sigma` is `A(u) = u Phi(u / sigma) + sigma
    phi(u / sigma)` (the mean of `max(X, 0)` for `X ~ N(u, sigma^2)`), so
    `k(u) = A(u + 1) - 2 A(u) + A(u - 1)`. `sum_j k(u - j) = 1` for every `u`: a sub-pixel
    shift changes neither the mean brightness nor, up to the aliasing that the PSF leaves
    (`|T^ G^|` at `1 - f` against `f`, f in cycles/px), the contrast of fine texture.

    Returns:
        `[2 reach + 2]` float64, non-negative, sums to 1 (renormalised after truncating the
        Gaussian at `reach - 1 >= 5 sigma`).
    """
    from scipy.special import ndtr

    m = np.arange(-reach, reach + 2, dtype=np.float64)
    u = frac - m
    if sigma == 0.0:
        k = np.maximum(1.0 - np.abs(u), 0.0)
    else:
        def ramp(x):
            z = x / sigma
            return x * ndtr(z) + sigma * np.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)

        k = np.maximum(ramp(u + 1.0) - 2.0 * ramp(u) + ramp(u - 1.0), 0.0)
    return k / k.sum()


class Renderer:
    """How the camera images the source at a sub-pixel window position (`simulate(render=)`).

    - "bandlimited": the camera of `pixel_weights` (piecewise-constant scene, Gaussian optics
      of `optical_blur` px, pixel-area integration), sampled exactly at every sub-pixel
      position; a separable filter per sub-frame (`cv2.sepFilter2D`, float64).
    - "bilinear": exact bilinear interpolation of the source, first smoothed by a sampled
      Gaussian of `optical_blur` px if that is > 0 (`scipy.ndimage.gaussian_filter`). Every
      sub-frame is then the sharp frame convolved with a non-negative 2x2 kernel, so the blur
      model holds to float rounding, but that kernel is a low-pass whose strength changes with
      the sub-pixel phase: fine texture flickers at its pixel rate as it moves, and the events
      record the flicker.
    """

    def __init__(self, render: str, optical_blur: float):
        self.mode = render
        self.sigma = float(optical_blur)
        # Source px the renderer reads beyond the crop on each side (one more on the far side).
        self.reach = int(math.ceil(1.0 + 5.0 * self.sigma)) if render == "bandlimited" else 0

    def prepare(self, src: np.ndarray) -> np.ndarray:
        """The source as the renderer samples it (bilinear: smoothed by the optics first)."""
        if self.mode == "bilinear" and self.sigma > 0:
            from scipy.ndimage import gaussian_filter

            sig = (self.sigma, self.sigma) + (0.0,) * (src.ndim - 2)
            return gaussian_filter(src, sig, mode="reflect", truncate=5.0)
        return src

    def __call__(self, src: np.ndarray, tl: np.ndarray, h: int, w: int) -> np.ndarray:
        """`[h, w]` (or `[h, w, C]`) float64 sub-frame whose top-left pixel centre is at source
        position `tl = (x, y)` (float)."""
        if self.mode == "bilinear":
            return _render(src, tl, h, w)
        import cv2

        r = self.reach
        ix, iy = int(math.floor(tl[0])), int(math.floor(tl[1]))
        kx = pixel_weights(float(tl[0] - ix), self.sigma, r)
        ky = pixel_weights(float(tl[1] - iy), self.sigma, r)
        patch = src[iy - r : iy + h + r + 1, ix - r : ix + w + r + 1]
        # OpenCV correlates: dst[y, x] = sum_ij ky[j] kx[i] patch[y + j, x + i] with anchor
        # (0, 0), which is `out[y, x] = sum_m k(f - m) src[i + y + m, ...]` shifted by `r`.
        out = cv2.sepFilter2D(
            np.ascontiguousarray(patch), cv2.CV_64F, kx, ky, anchor=(0, 0),
            borderType=cv2.BORDER_CONSTANT,
        )
        return out[:h, :w]

    def crop(self, src: np.ndarray, tl: np.ndarray, h: int, w: int) -> np.ndarray:
        """The sub-frame at an integer top-left (the pixel-aligned mid-exposure frame)."""
        if self.mode == "bilinear":
            return _crop(src, tl, h, w)
        return self(src, tl, h, w)


def rasterise_path_kernel(d: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Kernel (docs/contract.md convention) from displacements, bilinear weights.

    Args:
        d: `[M, 2]` content displacements `(dx, dy)` px relative to mid-exposure.
        weights: `[M]` time weights (default equal mass per sample); normalised to sum 1.

    Returns:
        `[k, k]` float32, odd `k` just large enough, sums to 1; displacement `(dx, dy)` lands
        at `K[k//2 + dy, k//2 + dx]`.
    """
    d = np.asarray(d, dtype=np.float64)
    wts = np.ones(len(d)) if weights is None else np.asarray(weights, dtype=np.float64)
    half = int(math.ceil(float(np.max(np.abs(d))) - 1e-9)) if len(d) else 0
    half = max(half, 0)
    k = 2 * half + 1
    ix = np.floor(d[:, 0])
    iy = np.floor(d[:, 1])
    fx = d[:, 0] - ix
    fy = d[:, 1] - iy
    ix = ix.astype(np.int64) + half
    iy = iy.astype(np.int64) + half
    # One spare row/column for the +1 neighbour; it only gets weight when |d| exceeds `half`
    # by the 1e-9 slack above.
    n = k + 1
    acc = np.zeros(n * n)
    for dy, wy in ((0, 1.0 - fy), (1, fy)):
        for dx, wx in ((0, 1.0 - fx), (1, fx)):
            acc += np.bincount((iy + dy) * n + (ix + dx), weights=wts * wy * wx, minlength=n * n)
    kern = acc.reshape(n, n)[:k, :k]
    return (kern / kern.sum()).astype(np.float32)


# ------------------------------------------------------------------------------------ ESIM


class Esim:
    """ESIM event generation, streamed over sub-frames, vectorised over pixels.

    Invariant (as in ESIM): `ref - C- < L < ref + C+` after every step, so within one interval
    the crossings are exactly the levels `ref + j C+` in `(L0, L1]` (rising) or `ref - j C-` in
    `[L1, L0)` (falling), `j = 1, 2, ...`.
    """

    def __init__(self, log0: np.ndarray, t0: float, c_pos, c_neg, refractory: float,
                 photoreceptor_hz: float | None = None):
        self.log = log0.ravel().astype(np.float64)
        self.ref = self.log.copy()
        self.t = float(t0)
        n = self.log.size
        # Scalars stay scalars (cheaper full-frame comparisons); per-pixel arrays are `[n]`.
        def per_pixel(c):
            return float(c) if np.ndim(c) == 0 else np.asarray(c, np.float64).reshape(n)

        self.c_pos, self.c_neg = per_pixel(c_pos), per_pixel(c_neg)
        self.refractory = float(refractory)
        self.last = np.full(n, -np.inf)  # last emitted event per pixel, s
        self.photoreceptor_hz = photoreceptor_hz  # None: an ideal pixel (`self.log` is L itself)

    @staticmethod
    def _at(c, idx):
        return c if isinstance(c, float) else c[idx]

    def step(self, log1: np.ndarray, t1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance to the next sub-frame; returns `(pixel index, t, polarity)` of its events.

        Events come sorted by time (stable: ties keep pixel order, then crossing rank).
        """
        log0, log1 = self.log, log1.ravel().astype(np.float64)
        t0, dt = self.t, float(t1) - self.t
        if self.photoreceptor_hz is not None:
            # The low-pass state moves towards the new sub-frame's L at the pixel's cut-off.
            intensity = np.maximum(np.exp(log1) - LOG_EPS, 0.0)
            cutoff = self.photoreceptor_hz * (255.0 * intensity + 20.0) / 275.0
            log1 = log0 + (1.0 - np.exp(-2.0 * np.pi * cutoff * dt)) * (log1 - log0)
        ref = self.ref
        # By the invariant, a pixel fires iff its end value reaches ref + C+ or ref - C-, and
        # then it moved that way in this interval: only the (few) firing pixels need more work.
        diff = log1 - ref
        act = np.flatnonzero((diff >= self.c_pos) | (diff <= -self.c_neg))
        da = diff[act]
        up = da > 0
        # Rounding in `ref` can leave a pixel an ulp past a level with no change in L; ESIM
        # needs the crossing inside (L0, L1], i.e. a move in the crossing's direction.
        moved = np.where(up, log1[act] > log0[act], log1[act] < log0[act])
        act, da, up = act[moved], da[moved], up[moved]
        self.log = log1
        self.t = float(t1)
        if act.size == 0:
            return act, np.zeros(0), np.zeros(0, np.int8)
        c = np.where(up, self._at(self.c_pos, act), self._at(self.c_neg, act))
        excess = np.abs(da)  # distance from the reference to the end value
        cnt = np.floor(excess / c)
        # Guard the floor against rounding: the last level must satisfy ESIM's `<= L1`.
        cnt -= cnt * c > excess
        cnt += (cnt + 1) * c <= excess
        cnt = np.maximum(cnt, 1).astype(np.int64)

        tot = int(cnt.sum())
        sign = np.where(up, 1.0, -1.0)
        first = np.cumsum(cnt) - cnt
        rank = np.arange(1, tot + 1) - np.repeat(first, cnt)  # crossing number 1..n per pixel
        sgn_e = np.repeat(sign, cnt)
        level = np.repeat(ref[act], cnt) + sgn_e * rank * np.repeat(c, cnt)
        l0 = np.repeat(log0[act], cnt)
        dl = np.repeat(log1[act], cnt) - l0
        # Crossing time by linear interpolation; clip keeps rounding inside the interval.
        t = t0 + np.clip((level - l0) / dl, 0.0, 1.0) * dt
        pix = np.repeat(act, cnt)
        pol = sgn_e.astype(np.int8)
        ref[act] += sign * cnt * c

        if self.refractory > 0.0:
            # ESIM: an event within `refractory` of the pixel's last *emitted* event is dropped,
            # the reference still moves. Crossings of one pixel are ranked 1..n in time order,
            # so a loop over the rank (not over pixels) is sequential where it must be.
            keep = np.ones(tot, bool)
            for j in range(1, int(cnt.max()) + 1):
                m = first[cnt >= j] + (j - 1)
                pj = pix[m]
                ok = t[m] - self.last[pj] >= self.refractory
                keep[m] = ok
                self.last[pj[ok]] = t[m][ok]
            pix, t, pol = pix[keep], t[keep], pol[keep]
        order = np.argsort(t, kind="stable")
        return pix[order], t[order], pol[order]


def esim(log_frames: np.ndarray, times: np.ndarray, c_pos=0.2, c_neg=0.2, refractory: float = 0.0):
    """ESIM on a stack of log frames (tests and small cases).

    Args:
        log_frames: `[K, h, w]` log intensity at `times`.
        times: `[K]` s, increasing.

    Returns:
        `(x, y, t, p)`, sorted by time (stable).
    """
    sim = Esim(log_frames[0], times[0], c_pos, c_neg, refractory)
    w = log_frames.shape[2]
    out = [sim.step(log_frames[k], times[k]) for k in range(1, len(times))]
    pix = np.concatenate([o[0] for o in out]) if out else np.zeros(0, np.int64)
    t = np.concatenate([o[1] for o in out]) if out else np.zeros(0)
    p = np.concatenate([o[2] for o in out]) if out else np.zeros(0, np.int8)
    return pix % w, pix // w, t, p


# ------------------------------------------------------------------------------ simulation


@dataclasses.dataclass(frozen=True, eq=False)
class Simulation:
    """A simulated exposure: events, blurred and sharp frames, and the true motion.

    Attributes:
        events: `Events`, t in s, over `[t_begin - margin T, t_end + margin T]` (roughly: the
            span is whole sub-frames, see `params["t_sim_begin"]`, `params["t_sim_end"]`).
        blurred: `[h, w]` or `[h, w, 3]` float32 in [0, 1], the exposure integral
            (trapezoid rule over the sub-frames), plus `frame_noise` if asked.
        sharp: `[h, w]` or `[h, w, 3]` float32, the sub-frame at `t_mid`.
        t_begin, t_end: the exposure, s.
        trajectory_times: `[M]` s, the sub-frame times (margins included).
        trajectory: `[M, 2]` px, content displacement `(dx, dy)` at those times, relative to
            `t_mid` (docs/contract.md: `d(t_mid) = 0`).
        kernel: `[k, k]` float32, ground-truth PSF (docs/contract.md convention).
        params: JSON-serialisable description (all arguments plus derived quantities).
        timings: wall time per stage, s (`setup`: source and plan; `frames`: blurred and
            sharp; `render`: grey
            sub-frames and their log; `events`: ESIM; `noise`; `sort`: merge, sort, packet;
            `total`). Not part of `params`, so `params` is deterministic.
    """

    events: Events
    blurred: np.ndarray
    sharp: np.ndarray
    t_begin: float
    t_end: float
    trajectory_times: np.ndarray
    trajectory: np.ndarray
    kernel: np.ndarray
    params: dict
    timings: dict
    _path: _Path = dataclasses.field(repr=False)
    _source: np.ndarray = dataclasses.field(repr=False)
    _tl_mid: np.ndarray = dataclasses.field(repr=False)
    _renderer: Renderer = dataclasses.field(repr=False)

    @property
    def t_mid(self) -> float:
        return 0.5 * (self.t_begin + self.t_end)

    def _s(self, t) -> np.ndarray:
        return (np.asarray(t, np.float64) - self.t_begin) / (self.t_end - self.t_begin)

    def displacement(self, t) -> np.ndarray:
        """`[..., 2]` px, true content displacement `d(t)` at times `t` (s, any shape)."""
        return -(self._path.pos(self._s(t)) - self._path.pos(self._s(self.t_mid)))

    def velocity(self, t) -> np.ndarray:
        """`[..., 2]` px/s, true content velocity `d'(t)` at times `t` (s, any shape)."""
        return -self._path.dpos(self._s(t)) / (self.t_end - self.t_begin)

    def frame_at(self, t: float) -> np.ndarray:
        """The noise-free sub-frame at time `t` (s, inside the simulated span), float32.

        Same rendering as the sub-frames: `frame_at(t_mid)` is `sharp`, and the content of
        `frame_at(t)` sits at `x + d(t)` for content at `x` in `sharp`.
        """
        lo, hi = self.params["t_sim_begin"], self.params["t_sim_end"]
        if not lo <= t <= hi:
            raise ValueError(f"frame_at: t = {t} s is outside the simulated span [{lo}, {hi}] s")
        h, w = self.sharp.shape[:2]
        tl = self._tl_mid - self.displacement(t)
        return self._renderer(self._source, tl, h, w).astype(np.float32)


def _events_and_params(
    setup: "_Setup", *, grey, colour, path, src_scale, tl_k, times, n_exp, exposure, step, timings,
) -> tuple[np.ndarray, dict[str, Any]]:
    """The events over the sub-frames (`_events`, with the per-pixel thresholds) and the
    `params` entries a single exposure and a sequence share (JSON-serialisable)."""
    o, w, h, renderer = setup.options, setup.w, setup.h, setup.renderer
    c_pos, c_neg = setup.c_pos, setup.c_neg
    rng_mismatch, rng_bg, rng_hot, _ = setup.rngs
    hot_pixels = int(o["hot_pixels"])
    cp, cn = mismatched_thresholds(rng_mismatch, o["threshold_sigma"], c_pos, c_neg, w * h)
    events, n_signal = _events(
        renderer, grey, tl_k, times, w, h, cp, cn, o["refractory"], o["background_rate"],
        hot_pixels, rng_bg, rng_hot, timings, o["photoreceptor_hz"],
    )
    return events, {
        "source": setup.src_desc,
        "source_scale": src_scale,
        "colour": colour,
        "pattern": path.name,
        "render": renderer.mode,
        "optical_blur": renderer.sigma,
        "sensor_size": [w, h],
        "blur_length": float(o["blur_length"]),
        "margin": float(o["margin"]),
        "subframe_step": float(o["subframe_step"]),
        "contrast_threshold": [c_pos, c_neg],
        "threshold_sigma": float(o["threshold_sigma"]),
        "refractory": float(o["refractory"]),
        "photoreceptor_hz": None if o["photoreceptor_hz"] is None else float(o["photoreceptor_hz"]),
        "background_rate": float(o["background_rate"]),
        "hot_pixels": hot_pixels,
        "hot_pixel_rate": HOT_PIXEL_RATE,
        "frame_noise": describe_frame_noise(o["frame_noise"]),
        "seed": int(o["seed"]),
        "log_eps": LOG_EPS,
        "n_subframes": int(len(times)),
        "n_subframes_exposure": int(n_exp + 1),
        "subframe_dt": exposure / n_exp,
        "max_subframe_displacement": step,
        "t_sim_begin": float(times[0]),
        "t_sim_end": float(times[-1]),
        "n_events": int(len(events)),
        "n_signal_events": int(n_signal),
        "units": {"t": "s", "trajectory": "px", "velocity": "px/s", "contrast_threshold": "log"},
    }


def simulate(
    image,
    pattern: str | Callable = "circle",
    *,
    sensor_size: tuple[int, int] = (320, 240),
    t_begin: float = 0.0,
    exposure: float = 0.04,
    blur_length: float = 40.0,
    margin: float = 0.25,
    subframe_step: float = 0.25,
    contrast_threshold: float | tuple[float, float] = (0.2, 0.2),
    threshold_sigma: float = 0.0,
    refractory: float = 0.0,
    background_rate: float = 0.0,
    hot_pixels: int = 0,
    frame_noise: float | ApsNoise = 0.0,
    render: str = RENDER,
    optical_blur: float = OPTICAL_BLUR,
    photoreceptor_hz: float | None = None,
    seed: int = 0,
) -> Simulation:
    """Simulate one blurred exposure with its events and ground truth.

    Args:
        image: source `[H, W]` or `[H, W, 3]` (float in [0, 1], uint8, uint16, bool), or the name
            of a scikit-image sample ("camera", "astronaut", "coffee", "chelsea", "rocket",
            "brick", "grass", "gravel", ...). For built-in patterns, a source too small for the
            window and its path is upscaled (`cv2.resize`, bicubic; `params["source_scale"]`).
            Events come from its luminance; frames keep its colour.
        pattern: "circle" (3/4 of a turn), "wave" (drift along x plus one period of a sinusoid
            along y), "spiral" (one turn, radius growing 0.5 -> 1.5 of its mean), "line"
            (constant velocity, 30 degrees below the x axis), all scaled so the path length over
            the exposure is `blur_length` and centred in the source; or a callable
            `f(s) -> (cx, cy)`, the window centre in source px (x = column, y = row), vectorised
            over `s = (t - t_begin) / exposure` and defined on `[-margin, 1 + margin]`, used as
            given (no scaling, no upscaling).
        sensor_size: `(width, height)` px.
        t_begin: exposure start, s.
        exposure: exposure duration `T`, s.
        blur_length: path length over the exposure, px (built-in patterns).
        margin: events are simulated over the exposure extended by `margin * T` each side.
        subframe_step: largest content motion between sub-frames, px (ESIM: <= ~0.5 px).
        contrast_threshold: `C` or `(C+, C-)`, log-intensity units.
        threshold_sigma: per-pixel threshold mismatch, `C (1 + N(0, sigma))`, clipped at
            `MIN_THRESHOLD`; fixed per pixel for the whole simulation.
        refractory: s; an event closer than this to its pixel's previous emitted event is
            dropped (the reference level still moves, as in ESIM).
        background_rate: background activity, Hz per pixel (Poisson, uniform times over the
            simulated span, random polarity); not subject to the refractory period.
        hot_pixels: number of hot pixels (distinct, random), each firing a Poisson train at
            `HOT_PIXEL_RATE` (1 kHz) with its own fixed random polarity.
        frame_noise: sigma of Gaussian noise added to the blurred frame (then clipped to [0, 1]),
            or an `ApsNoise` (a DAVIS-like APS: shot, read, fixed-pattern and column noise, then
            quantisation).
        render: camera model, "bandlimited" (Gaussian optics of `optical_blur` px and pixel
            area integration, sampled exactly at sub-pixel positions) or "bilinear" (bilinear
            interpolation of the source, first smoothed by `optical_blur` px if > 0); see the
            module docstring for the blur model's precision with each.
        optical_blur: Gaussian optical PSF sigma, px (0 = none; 0.5 is what
            benchmarks/table1.py uses with "bandlimited"). The sharp reference is the camera's
            image too (it includes the optics).
        photoreceptor_hz: the photoreceptor's cut-off for a white pixel, Hz (lower in darker
            pixels; see the module docstring), or None for an ideal pixel (default).
        seed: seeds every random choice; each noise source draws from its own stream, so
            turning one on does not change another's draws.

    Returns:
        A `Simulation`. The mid-exposure crop is pixel-aligned (the path is shifted by under
        half a pixel to make it so), which makes `sharp` the camera's image of an exact crop of
        the source; the blur model `convolve2d(sharp, kernel, "same") == blurred` holds away
        from a `k // 2` border (without `frame_noise`) to float rounding with
        `render="bilinear"`, to the precision of the bilinear splat with "bandlimited"
        (docs/calibration.md#render-and-optical_blur).
    """
    clock = time.perf_counter
    t_start = clock()
    setup = _setup(
        "simulate", image, sensor_size, contrast_threshold, seed, exposure=exposure,
        blur_length=blur_length, margin=margin, subframe_step=subframe_step,
        threshold_sigma=threshold_sigma,
        refractory=refractory, background_rate=background_rate, hot_pixels=hot_pixels,
        frame_noise=frame_noise, render=render, optical_blur=optical_blur,
        photoreceptor_hz=photoreceptor_hz,
    )
    src, w, h, renderer, rng_frame = setup.src, setup.w, setup.h, setup.renderer, setup.rngs[3]
    t_begin, exposure = float(t_begin), float(exposure)

    path = _Path(pattern, float(blur_length))

    # Sub-frame times: n_exp steps over the exposure (even, so t_mid is a sub-frame), n_m more
    # on each side; grow n_exp until no step moves the content more than `subframe_step`.
    s_dense = np.linspace(-margin, 1.0 + margin, 4001)
    n_exp = _first_step_count(path, s_dense, subframe_step)
    while True:
        n_m = math.ceil(margin * n_exp - 1e-9)
        k = np.arange(-n_m, n_exp + n_m + 1)
        s_k = k / n_exp
        c_k = path.pos(s_k)
        step = _max_step(c_k)
        if step <= subframe_step:
            break
        n_exp += 2
    i_mid = n_m + n_exp // 2
    times = t_begin + s_k * exposure
    d_k = -(c_k - c_k[i_mid])  # content displacement, px

    half = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    src, src_scale, c_k = _place(path, c_k, src, w, h, renderer.reach)
    tl_mid = np.round(c_k[i_mid] - half)  # pixel-aligned crop at mid-exposure
    tl_k = tl_mid - d_k
    _check_inside("simulate", tl_k, src, w, h, renderer.reach)
    src = renderer.prepare(src)

    timings = {"setup": clock() - t_start}
    t0 = clock()
    colour = src.ndim == 3
    grey = luminance(src)
    exp_idx = np.arange(n_m, n_m + n_exp + 1)
    wts = trapezoid_weights(n_exp)
    sharp = renderer.crop(src, tl_mid, h, w)
    blurred = _integrate(renderer, src, tl_k[exp_idx], wts, h, w)
    blurred = np.clip(frame_noise_model(frame_noise, blurred.shape, rng_frame)(blurred), 0.0, 1.0)
    kernel = rasterise_path_kernel(d_k[exp_idx], wts)
    timings["frames"] = clock() - t0

    events, common = _events_and_params(
        setup, grey=grey, colour=colour, path=path, src_scale=src_scale, tl_k=tl_k, times=times,
        n_exp=n_exp, exposure=exposure, step=step, timings=timings,
    )

    params: dict[str, Any] = {
        **common,
        "t_begin": t_begin,
        "t_end": t_begin + exposure,
        "exposure": exposure,
        "crop_top_left_mid": [float(v) for v in tl_mid],
        "kernel_size": int(kernel.shape[0]),
    }
    timings["total"] = clock() - t_start
    return Simulation(
        events=events,
        blurred=blurred.astype(np.float32),
        sharp=sharp.astype(np.float32),
        t_begin=t_begin,
        t_end=t_begin + exposure,
        trajectory_times=times,
        trajectory=d_k,
        kernel=kernel,
        params=params,
        timings=timings,
        _path=path,
        _source=src,
        _tl_mid=tl_mid,
        _renderer=renderer,
    )


# ------------------------------------------------------------------- shared simulation steps


def _check_options(
    name: str, sensor_size, contrast_threshold, *, exposure, blur_length, margin, subframe_step,
    threshold_sigma, refractory, background_rate, hot_pixels, frame_noise, render, optical_blur,
    photoreceptor_hz,
) -> tuple[int, int, float, float]:
    """Validate the options `simulate` and `simulate_sequence` share; `(w, h, C+, C-)`."""
    try:
        w, h = (int(v) for v in sensor_size)
    except (TypeError, ValueError):
        msg = f"{name}: sensor_size must be (width, height), got {sensor_size!r}"
        raise InputError(msg) from None
    if w < 1 or h < 1:
        raise InputError(f"{name}: sensor_size must be positive, got {sensor_size!r}")
    if np.ndim(contrast_threshold) == 0:
        c_pos = c_neg = float(contrast_threshold)
    else:
        c_pos, c_neg = (float(c) for c in contrast_threshold)
    checks = (
        (exposure > 0, "exposure must be > 0 s"),
        (blur_length >= 0, "blur_length must be >= 0 px"),
        (margin >= 0, "margin must be >= 0"),
        (subframe_step > 0, "subframe_step must be > 0 px"),
        (c_pos > 0 and c_neg > 0, "contrast thresholds must be > 0"),
        (threshold_sigma >= 0, "threshold_sigma must be >= 0"),
        (refractory >= 0, "refractory must be >= 0 s"),
        (photoreceptor_hz is None or (math.isfinite(photoreceptor_hz) and photoreceptor_hz > 0),
         f"photoreceptor_hz must be None or > 0 Hz, got {photoreceptor_hz!r}"),
        (background_rate >= 0, "background_rate must be >= 0 Hz"),
        (0 <= int(hot_pixels) <= w * h, "hot_pixels must be in [0, width * height]"),
        (isinstance(frame_noise, ApsNoise) or frame_noise >= 0, "frame_noise must be >= 0 or an ApsNoise"),
        (render in RENDERS, f"render must be one of {', '.join(RENDERS)}, got {render!r}"),
        (0 <= optical_blur <= 10 and math.isfinite(optical_blur),
         f"optical_blur must be in [0, 10] px, got {optical_blur!r}"),
    )
    for ok, msg in checks:
        if not ok:
            raise InputError(f"{name}: {msg}")
    return w, h, c_pos, c_neg


class _Setup(NamedTuple):
    """The start `simulate` and `simulate_sequence` share (`_setup`)."""

    src: np.ndarray  # the loaded source image
    src_desc: str
    w: int
    h: int
    c_pos: float
    c_neg: float
    renderer: Renderer
    rngs: tuple  # four `np.random.Generator`: threshold mismatch, background, hot pixels, frame
    options: dict  # the options as given, `seed` included


def _setup(name: str, image, sensor_size, contrast_threshold, seed, **options) -> _Setup:
    """Load the source, check the options (`_check_options`), build the renderer and the
    random streams: what `simulate` and `simulate_sequence` share before their paths."""
    src, src_desc = load_source(image)
    w, h, c_pos, c_neg = _check_options(name, sensor_size, contrast_threshold, **options)
    renderer = Renderer(options["render"], options["optical_blur"])
    rngs = tuple(np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4))
    return _Setup(src, src_desc, w, h, c_pos, c_neg, renderer, rngs, {**options, "seed": seed})


def _first_step_count(path: _Path, s_dense: np.ndarray, subframe_step: float) -> int:
    """Even number of sub-frame steps per exposure at which the path's top speed over
    `s_dense` moves the content at most `subframe_step` px per step (at least 2)."""
    speed = float(np.max(np.hypot(*path.dpos(s_dense).T)))  # px per unit s
    return max(2, 2 * math.ceil(speed / subframe_step / 2.0))


def _max_step(c_k: np.ndarray) -> float:
    """Largest distance between consecutive rows of `[K, 2]` positions, px."""
    return float(np.max(np.hypot(*np.diff(c_k, axis=0).T))) if len(c_k) > 1 else 0.0


def _place(path: _Path, c_k: np.ndarray, src: np.ndarray, w: int, h: int, reach: int = 0):
    """Place a built-in path in the middle of the source, upscaling a source that is too small.

    Sets `path.offset`. Returns `(src, source_scale, c_k + offset)`; callables are used as given.
    """
    lo, hi = c_k.min(0), c_k.max(0)
    src_scale = 1.0
    if path.builtin:
        # 1 px for bilinear, the renderer's reach each side, slack for rounding
        need = np.array([w, h]) + np.ceil(hi - lo) + 4 + 2 * reach
        have = np.array([src.shape[1], src.shape[0]])
        if np.any(need > have):
            import cv2

            src_scale = float(np.max(need / have))
            size = tuple(int(math.ceil(v * src_scale)) for v in have)
            src = np.clip(cv2.resize(src, size, interpolation=cv2.INTER_CUBIC), 0.0, 1.0)
            have = np.array([src.shape[1], src.shape[0]])
        path.offset = (have - 1) / 2.0 - (lo + hi) / 2.0
        c_k = c_k + path.offset
    return src, src_scale, c_k


def _check_inside(name: str, tl_k: np.ndarray, src: np.ndarray, w: int, h: int, reach: int = 0) -> None:
    if (
        np.floor(tl_k.min(0)).min() - reach < 0
        or np.floor(tl_k[:, 0].max()) + w + 1 + reach > src.shape[1]
        or np.floor(tl_k[:, 1].max()) + h + 1 + reach > src.shape[0]
    ):
        raise InputError(
            f"{name}: the {w}x{h} window leaves the {src.shape[1]}x{src.shape[0]} source "
            "along the path (including the margins)"
        )


def trapezoid_weights(n_exp: int) -> np.ndarray:
    """`[n_exp + 1]` trapezoid-rule weights of the sub-frames of one exposure (sum 1)."""
    wts = np.full(n_exp + 1, 1.0 / n_exp)
    wts[[0, -1]] *= 0.5
    return wts


def _crop(src: np.ndarray, tl: np.ndarray, h: int, w: int) -> np.ndarray:
    """Exact crop at an integer top-left `(x, y)`."""
    return src[int(tl[1]) : int(tl[1]) + h, int(tl[0]) : int(tl[0]) + w]


def _integrate(
    renderer: Renderer, src: np.ndarray, tl: np.ndarray, wts: np.ndarray, h: int, w: int
) -> np.ndarray:
    """Blurred frame: weighted sum of the sub-frames rendered at top-lefts `tl` `[K, 2]`."""
    blurred = np.zeros((h, w) + src.shape[2:])
    for tl_i, wt in zip(tl, wts):
        blurred += wt * renderer(src, tl_i, h, w)
    return blurred


def mismatched_thresholds(rng, threshold_sigma: float, c_pos: float, c_neg: float, n: int):
    """Per-pixel thresholds `C (1 + N(0, sigma))` (clipped), or the scalars without mismatch."""
    if threshold_sigma > 0:
        mism = rng.normal(0.0, threshold_sigma, (2, n))
        cp = np.maximum(c_pos * (1.0 + mism[0]), MIN_THRESHOLD)
        cn = np.maximum(c_neg * (1.0 + mism[1]), MIN_THRESHOLD)
        return cp, cn
    return c_pos, c_neg


def _events(
    renderer, grey, tl_k, times, w, h, cp, cn, refractory, background_rate, hot_pixels, rng_bg, rng_hot,
    timings, photoreceptor_hz=None,
) -> tuple[Events, int]:
    """One continuous ESIM run over the sub-frames at `tl_k` `[K, 2]`, `times` `[K]` s, then
    background activity and hot pixels over `[times[0], times[-1]]`.

    Adds the `render`, `events`, `noise` and `sort` stages to `timings`. Returns the packet and
    the number of signal (ESIM) events.
    """
    clock = time.perf_counter
    t0 = clock()
    log_first = np.log(renderer(grey, tl_k[0], h, w) + LOG_EPS)
    t_render, t_events = clock() - t0, 0.0
    esim = Esim(log_first, times[0], cp, cn, refractory, photoreceptor_hz)
    parts = []
    for i in range(1, len(times)):
        t1 = clock()
        log_i = np.log(renderer(grey, tl_k[i], h, w) + LOG_EPS)
        t2 = clock()
        parts.append(esim.step(log_i, times[i]))
        t_render += t2 - t1
        t_events += clock() - t2
    timings["render"] = t_render
    t0 = clock()
    pix = np.concatenate([q[0] for q in parts]) if parts else np.zeros(0, np.int64)
    ev_t = np.concatenate([q[1] for q in parts]) if parts else np.zeros(0)
    ev_p = np.concatenate([q[2] for q in parts]) if parts else np.zeros(0, np.int8)
    n_signal = len(ev_t)
    timings["events"] = t_events + clock() - t0
    t0 = clock()

    t_lo, t_hi = float(times[0]), float(times[-1])
    span = t_hi - t_lo
    extra_pix, extra_t, extra_p = [], [], []
    if background_rate > 0:
        nb = int(rng_bg.poisson(background_rate * w * h * span))
        extra_pix.append(rng_bg.integers(0, w * h, nb))
        extra_t.append(rng_bg.uniform(t_lo, t_hi, nb))
        extra_p.append(rng_bg.choice(np.array([-1, 1], np.int8), nb))
    if hot_pixels > 0:
        hot = rng_hot.choice(w * h, hot_pixels, replace=False)
        hot_pol = rng_hot.choice(np.array([-1, 1], np.int8), hot_pixels)
        counts = rng_hot.poisson(HOT_PIXEL_RATE * span, hot_pixels)
        extra_pix.append(np.repeat(hot, counts))
        extra_t.append(rng_hot.uniform(t_lo, t_hi, int(counts.sum())))
        extra_p.append(np.repeat(hot_pol, counts))
    timings["noise"] = clock() - t0
    t0 = clock()
    if extra_pix:
        pix = np.concatenate([pix, *extra_pix])
        ev_t = np.concatenate([ev_t, *extra_t])
        ev_p = np.concatenate([ev_p, *extra_p])
        # Each sub-frame interval's events are sorted and the intervals are in order, so only
        # merging in the noise needs a sort.
        order = np.argsort(ev_t, kind="stable")
        pix, ev_t, ev_p = pix[order], ev_t[order], ev_p[order]
    events = Events(
        (pix % w).astype(np.int32), (pix // w).astype(np.int32), ev_t, ev_p, (w, h),
        source="simulate",
    )
    timings["sort"] = clock() - t0
    return events, n_signal


# --------------------------------------------------------------------------------- sequences


class _SequenceMotion:
    """The window's top-left `tl(s)` over a sequence, px, `s = (t - t0) / exposure`.

    Inside each exposure (and the margins before the first and after the last) the path is
    `c(s) + delta_i`, with the constant `delta_i` (under half a pixel per axis) that makes
    frame `i`'s mid-exposure crop pixel-aligned, exactly as `simulate` does for one frame. In
    the gap between exposures `i` and `i + 1`, `delta` moves from `delta_i` to `delta_{i+1}`
    along a smoothstep (zero slope at both ends, so the velocity stays continuous).
    """

    def __init__(self, path: _Path, starts, ends, c_mid, tl_mid, half):
        self.path = path
        self.starts = np.asarray(starts, np.float64)  # [n] exposure starts, s units
        self.ends = np.asarray(ends, np.float64)  # [n]
        self.c_mid = np.asarray(c_mid, np.float64)  # [n, 2] path at each mid-exposure
        self.tl_mid = np.asarray(tl_mid, np.float64)  # [n, 2] integer crops
        self.half = np.asarray(half, np.float64)
        self.delta = self.tl_mid - (self.c_mid - self.half)  # [n, 2]

    def _segments(self, s):
        n = len(self.starts)
        j = np.clip(np.searchsorted(self.starts, s, side="right") - 1, 0, n - 1)
        # Tolerance: an exposure's last sub-frame time may round a hair past its end.
        in_exp = (s <= self.ends[j] + 1e-9) | (j == n - 1)
        jn = np.minimum(j + 1, n - 1)
        gap = np.where(in_exp, 1.0, self.starts[jn] - self.ends[j])
        u = np.where(in_exp, 0.0, np.clip((s - self.ends[j]) / gap, 0.0, 1.0))
        return j, jn, in_exp, gap, u

    def tl(self, s) -> np.ndarray:
        """`[..., 2]` window top-left, px, at `s` (any shape)."""
        s = np.asarray(s, np.float64)
        c = self.path.pos(s)
        j, jn, in_exp, _, u = self._segments(s)
        inside = self.tl_mid[j] + (c - self.c_mid[j])
        sm = (u * u * (3.0 - 2.0 * u))[..., None]
        between = c - self.half + self.delta[j] + sm * (self.delta[jn] - self.delta[j])
        return np.where(in_exp[..., None], inside, between)

    def dtl(self, s) -> np.ndarray:
        """`[..., 2]` derivative of `tl` in px per unit `s`."""
        s = np.asarray(s, np.float64)
        j, jn, in_exp, gap, u = self._segments(s)
        dsm = (6.0 * u * (1.0 - u) / gap)[..., None]
        extra = np.where(in_exp[..., None], 0.0, dsm * (self.delta[jn] - self.delta[j]))
        return self.path.dpos(s) + extra


def _sequence_times(n_frames: int, frame_interval: float, exposure: float, margin: float, n_exp: int):
    """Sub-frame times of a sequence, s relative to the first exposure start.

    Each exposure gets `n_exp` equal steps (its ends and its middle are sub-frames); each gap
    the fewest equal steps no longer than an exposure step; the margins `ceil(margin n_exp)`
    exposure steps before the first and after the last exposure.

    Returns:
        `(tau, exp_idx)`: `[K]` times, s, increasing; `[n_frames, n_exp + 1]` indices of each
        exposure's sub-frames.
    """
    n_m = math.ceil(margin * n_exp - 1e-9)
    k = np.arange(n_exp + 1)
    gap = frame_interval - exposure
    n_g = max(1, math.ceil(gap / exposure * n_exp - 1e-9))
    parts = [-(np.arange(n_m, 0, -1) / n_exp) * exposure]
    exp_idx = []
    count = n_m
    for i in range(n_frames):
        start = i * frame_interval
        parts.append(start + (k / n_exp) * exposure)
        exp_idx.append(count + k)
        count += n_exp + 1
        if i + 1 < n_frames:
            parts.append(start + exposure + gap * (np.arange(1, n_g) / n_g))
            count += n_g - 1
    last_end = (n_frames - 1) * frame_interval + exposure
    parts.append(last_end + (np.arange(1, n_m + 1) / n_exp) * exposure)
    return np.concatenate(parts), np.array(exp_idx)


@dataclasses.dataclass(frozen=True, eq=False)
class SequenceFrame:
    """One frame of a `SimulatedSequence`.

    Attributes:
        blurred: `[h, w]` or `[h, w, 3]` float32 in [0, 1], the exposure integral (plus
            `frame_noise`).
        sharp: `[h, w]` or `[h, w, 3]` float32, the sub-frame at this frame's mid-exposure.
        t_begin, t_end: the exposure, s.
        trajectory_times: `[M]` s, the exposure's sub-frame times.
        trajectory: `[M, 2]` px, content displacement at those times relative to this frame's
            mid-exposure (docs/contract.md: `d(t_mid) = 0`).
        kernel: `[k, k]` float32 ground-truth PSF (docs/contract.md convention):
            `convolve2d(sharp, kernel, "same") == blurred` away from the border (to the
            renderer's precision, see the module docstring).
    """

    blurred: np.ndarray
    sharp: np.ndarray
    t_begin: float
    t_end: float
    trajectory_times: np.ndarray
    trajectory: np.ndarray
    kernel: np.ndarray

    @property
    def t_mid(self) -> float:
        return 0.5 * (self.t_begin + self.t_end)


@dataclasses.dataclass(frozen=True, eq=False)
class SimulatedSequence:
    """Consecutive exposures with gaps, one continuous event stream, and the true motion.

    Attributes:
        events: `Events`, t in s, from one ESIM run over the whole span (the first exposure
            start minus `margin * exposure` to the last exposure end plus as much).
        frames: the `SequenceFrame`s, in time order.
        params: JSON-serialisable description (arguments plus derived quantities).
        timings: wall time per stage, s (as `Simulation.timings`).
    """

    events: Events
    frames: tuple[SequenceFrame, ...]
    params: dict
    timings: dict
    _motion: _SequenceMotion = dataclasses.field(repr=False)
    _source: np.ndarray = dataclasses.field(repr=False)
    _t0: float = dataclasses.field(repr=False)
    _exposure: float = dataclasses.field(repr=False)
    _renderer: Renderer = dataclasses.field(repr=False)

    def __len__(self) -> int:
        return len(self.frames)

    def _s(self, t) -> np.ndarray:
        return (np.asarray(t, np.float64) - self._t0) / self._exposure

    def displacement(self, t, t_ref: float) -> np.ndarray:
        """`[..., 2]` px, true content displacement from time `t_ref` to times `t` (s): content
        at `x` at `t_ref` is at `x + displacement(t, t_ref)` at `t`."""
        return -(self._motion.tl(self._s(t)) - self._motion.tl(self._s(t_ref)))

    def velocity(self, t) -> np.ndarray:
        """`[..., 2]` px/s, true content velocity at times `t` (s, any shape)."""
        return -self._motion.dtl(self._s(t)) / self._exposure

    def shift(self, i: int, j: int) -> np.ndarray:
        """`(dx, dy)` px, content displacement from frame `i`'s mid-exposure to frame `j`'s:
        `frames[j].sharp[y + dy, x + dx] == frames[i].sharp[y, x]` (an integer shift: every
        mid-exposure crop is pixel-aligned)."""
        return self.displacement(self.frames[j].t_mid, self.frames[i].t_mid)

    def frame_at(self, t: float) -> np.ndarray:
        """The noise-free sub-frame at time `t` (s, inside the simulated span), float32;
        `frame_at(frames[i].t_mid)` is `frames[i].sharp`."""
        lo, hi = self.params["t_sim_begin"], self.params["t_sim_end"]
        if not lo <= t <= hi:
            raise ValueError(f"frame_at: t = {t} s is outside the simulated span [{lo}, {hi}] s")
        h, w = self.frames[0].sharp.shape[:2]
        return self._renderer(self._source, self._motion.tl(self._s(t)), h, w).astype(np.float32)


def simulate_sequence(
    image,
    pattern: str | Callable = "circle",
    *,
    n_frames: int = 5,
    sensor_size: tuple[int, int] = (320, 240),
    t_begin: float = 0.0,
    exposure: float = 0.04,
    frame_interval: float = 0.05,
    blur_length: float = 40.0,
    margin: float = 0.25,
    subframe_step: float = 0.25,
    contrast_threshold: float | tuple[float, float] = (0.2, 0.2),
    threshold_sigma: float = 0.0,
    refractory: float = 0.0,
    background_rate: float = 0.0,
    hot_pixels: int = 0,
    frame_noise: float | ApsNoise = 0.0,
    render: str = RENDER,
    optical_blur: float = OPTICAL_BLUR,
    photoreceptor_hz: float | None = None,
    seed: int = 0,
) -> SimulatedSequence:
    """Simulate consecutive blurred exposures with gaps, events throughout, and ground truth.

    Frame `i` is exposed over `[t_begin + i * frame_interval, ... + exposure]`. The crop window
    follows one continuous path over the whole sequence, and one ESIM run covers the span (the
    gaps included), so the events between two frames carry their relative motion. Each frame
    obeys the same conventions as `simulate`: `sharp` is its pixel-aligned mid-exposure crop and
    `convolve2d(sharp, kernel, "same") == blurred` away from the border, to float rounding with
    `render="bilinear"` and to the precision the module docstring gives with "bandlimited".

    Args:
        image, sensor_size, margin, subframe_step, contrast_threshold, threshold_sigma,
            refractory, background_rate, hot_pixels, frame_noise, render, optical_blur,
            photoreceptor_hz, seed:
            as `simulate` (`frame_noise` is drawn independently per frame; every frame, the
            events and `frame_at` use the same renderer).
        pattern: as `simulate`, with `s = (t - t_begin) / exposure` counted from the first
            exposure start (frame `i` spans `s` in `[i r, i r + 1]`, `r = frame_interval /
            exposure`). Circle (3/4 turn per exposure), wave (one period per exposure) and line
            repeat per exposure; the spiral keeps one turn per exposure while its radius grows
            0.5 -> 1.5 over the whole sequence. A callable `f(s) -> (cx, cy)` is used as given.
        n_frames: number of exposures (>= 1).
        t_begin: first exposure start, s.
        exposure: each exposure's duration, s.
        frame_interval: exposure start to start, s; must exceed `exposure` (the gaps carry the
            sub-pixel re-alignment of consecutive mid-exposure crops, under half a pixel per
            axis, smoothly: see `_SequenceMotion`).
        blur_length: mean path length per exposure, px (built-in patterns; exact for every
            exposure of circle, wave and line; `params["blur_lengths"]` has each frame's).

    Returns:
        A `SimulatedSequence`; `shift(i, j)` is the true content displacement between the
        mid-exposures of frames `i` and `j`, `displacement(t, t_ref)` the true motion anywhere.
    """
    clock = time.perf_counter
    t_start = clock()
    name = "simulate_sequence"
    setup = _setup(
        name, image, sensor_size, contrast_threshold, seed, exposure=exposure,
        blur_length=blur_length, margin=margin, subframe_step=subframe_step,
        threshold_sigma=threshold_sigma,
        refractory=refractory, background_rate=background_rate, hot_pixels=hot_pixels,
        frame_noise=frame_noise, render=render, optical_blur=optical_blur,
        photoreceptor_hz=photoreceptor_hz,
    )
    src0, w, h, renderer, rng_frame = setup.src, setup.w, setup.h, setup.renderer, setup.rngs[3]
    if int(n_frames) != n_frames or n_frames < 1:
        raise InputError(f"{name}: n_frames must be a positive integer, got {n_frames!r}")
    if not frame_interval > exposure:
        raise InputError(
            f"{name}: frame_interval ({frame_interval} s) must exceed exposure ({exposure} s): "
            "consecutive exposures need a gap"
        )
    n_frames = int(n_frames)
    t_begin, exposure, frame_interval = float(t_begin), float(exposure), float(frame_interval)
    ratio = frame_interval / exposure
    starts = np.arange(n_frames) * ratio  # exposure starts in s units
    span = float(starts[-1] + 1.0)
    path = _Path(pattern, float(blur_length), starts=tuple(starts), span=span)
    half = np.array([(w - 1) / 2.0, (h - 1) / 2.0])

    s_dense = np.linspace(-margin, span + margin, 4001 * math.ceil(span + 2 * margin))
    n_exp = _first_step_count(path, s_dense, subframe_step)
    while True:
        tau, exp_idx = _sequence_times(n_frames, frame_interval, exposure, margin, n_exp)
        s_k = tau / exposure
        i_mid = exp_idx[:, n_exp // 2]
        path.offset = np.zeros(2)
        src, src_scale, c_k = _place(path, path.pos(s_k), src0, w, h, renderer.reach)
        c_mid = c_k[i_mid]
        tl_mid = np.round(c_mid - half)  # pixel-aligned crop at each mid-exposure
        # Exposure ends in s from the sub-frame times themselves (no rounding mismatch).
        s_starts, s_ends = s_k[exp_idx[:, 0]], s_k[exp_idx[:, -1]]
        motion = _SequenceMotion(path, s_starts, s_ends, c_mid, tl_mid, half)
        tl_k = motion.tl(s_k)
        step = _max_step(tl_k)
        if step <= subframe_step:
            break
        n_exp += 2
    _check_inside(name, tl_k, src, w, h, renderer.reach)
    src = renderer.prepare(src)
    times = t_begin + tau

    timings = {"setup": clock() - t_start}
    t0 = clock()
    colour = src.ndim == 3
    grey = luminance(src)
    wts = trapezoid_weights(n_exp)
    frames = []
    add_noise = frame_noise_model(frame_noise, (h, w), rng_frame)  # one sensor: one fixed pattern
    for i in range(n_frames):
        idx = exp_idx[i]
        blurred = add_noise(_integrate(renderer, src, tl_k[idx], wts, h, w))
        d_k = -(tl_k[idx] - tl_mid[i])
        frames.append(
            SequenceFrame(
                blurred=np.clip(blurred, 0.0, 1.0).astype(np.float32),
                sharp=renderer.crop(src, tl_mid[i], h, w).astype(np.float32),
                t_begin=t_begin + i * frame_interval,
                t_end=t_begin + i * frame_interval + exposure,
                trajectory_times=times[idx],
                trajectory=d_k,
                kernel=rasterise_path_kernel(d_k, wts),
            )
        )
    timings["frames"] = clock() - t0

    events, common = _events_and_params(
        setup, grey=grey, colour=colour, path=path, src_scale=src_scale, tl_k=tl_k, times=times,
        n_exp=n_exp, exposure=exposure, step=step, timings=timings,
    )
    blur_lengths = [float(np.sum(np.hypot(*np.diff(tl_k[idx], axis=0).T))) for idx in exp_idx]
    params: dict[str, Any] = {
        **common,
        "n_frames": n_frames,
        "t_begin": t_begin,
        "exposure": exposure,
        "frame_interval": frame_interval,
        "gap": frame_interval - exposure,
        "frame_t_begin": [f.t_begin for f in frames],
        "frame_t_end": [f.t_end for f in frames],
        "blur_lengths": blur_lengths,
        "crop_top_left_mid": [[float(v) for v in tl] for tl in tl_mid],
        "shifts_between_consecutive_mids": [
            [float(v) for v in -(tl_mid[i + 1] - tl_mid[i])] for i in range(n_frames - 1)
        ],
        "kernel_sizes": [int(f.kernel.shape[0]) for f in frames],
    }
    timings["total"] = clock() - t_start
    return SimulatedSequence(
        events=events, frames=tuple(frames), params=params, timings=timings, _motion=motion,
        _source=src, _t0=t_begin, _exposure=exposure, _renderer=renderer,
    )


# ------------------------------------------------------------------------------- writing


def write_simulation(sim: Simulation, out_dir, *, events_format: str = "npz") -> dict[str, str]:
    """Write a simulation to `out_dir` (created if needed), each file atomically.

    Files: `events.<events_format>` (any format `jaxdeblur.io.write_events` writes: "npz",
    "txt", "csv", "h5"), `blurred.png` and `sharp.png` (16-bit, grey or RGB), `kernel_gt.npy`
    (float32), `meta.json` (exposure in s, units, parameters, event count, sensor size). An
    empty event set is refused by `write_events` (`InputError`).

    Returns:
        `{role: path}` of the files written.
    """
    # File formats live in io.py; imported here so `import jaxdeblur._simulate` stays light.
    from .io import ImageInfo, atomic_write, write_events, write_image

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {
        "events": out / f"events.{events_format}",
        "blurred": out / "blurred.png",
        "sharp": out / "sharp.png",
        "kernel": out / "kernel_gt.npy",
        "meta": out / "meta.json",
    }
    write_events(files["events"], sim.events)
    like = ImageInfo(16, 3 if sim.sharp.ndim == 3 else 1)
    write_image(files["blurred"], sim.blurred, like=like)
    write_image(files["sharp"], sim.sharp, like=like)
    with atomic_write(files["kernel"]) as tmp:
        np.save(tmp, sim.kernel.astype(np.float32))
    meta = {
        "t_begin": sim.t_begin,
        "t_end": sim.t_end,
        "units": {
            "time": "s",
            "kernel": "docs/contract.md convention",
            "images": "16-bit PNG, [0, 1] scaled by 65535",
        },
        "sensor_size": list(sim.events.sensor_size),
        "n_events": len(sim.events),
        "events_file": files["events"].name,
        "params": sim.params,
    }
    with atomic_write(files["meta"]) as tmp:
        tmp.write_text(json.dumps(meta, indent=2) + "\n")
    return {k: str(v) for k, v in files.items()}
