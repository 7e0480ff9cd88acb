"""Camera shake with rotation: a frame and its events rendered along a turning camera, with the
exact kernel field.

The camera turns about its optical centre (pitch, yaw and roll) while the source image sits at
infinity, so every sub-frame is a homography of the mid-exposure view, `q = K R(t) K^-1 p`:
the blur varies over the frame (roll turns the corners; with a short focal length, yaw and
pitch move the edges further than the centre). The source is imaged by a virtual camera of
`OVERSAMPLE` times the focal length whose view contains every rotated view; sub-frames are sampled from it
bilinearly at `OVERSAMPLE` samples per pixel and axis (`cv2.remap`), averaged over each
pixel's area, and fed to the same ESIM as `simulate`. The ground truth is exact in
the model the simulator renders: the sharp frame at mid-exposure, the blurred frame (the
trapezoid rule over the sub-frames), and the PSF at any point, rasterised from that point's
own path (`Simulation.kernel_at`, `kernel_field`).

Conventions: `phi(s)` is the content's rotation vector (rad, about the camera's x, y, z axes)
at normalised time `s = (t - t_begin) / T`, zero at mid-exposure: a bearing `b` of the
mid-exposure view is seen at `R(phi(s)) b` at time `s` (`_motion.Rotation`'s convention, so a
window's parameters are differences of `phi`).
"""

import dataclasses
import math
from typing import Any

import numpy as np

from ._aps import ApsNoise, describe_frame_noise, frame_noise_model
from ._errors import InputError
from ._image import luminance
from ._events import Events
from ._simulate import (
    LOG_EPS, Esim, load_source, mismatched_thresholds, trapezoid_weights,
    rasterise_path_kernel,
)

#: Horizontal field of view of the default intrinsics, degrees (a DAVIS346's 18.5 um pixels
#: behind a 4.5 mm lens: fx = 243 px on its 346 px width).
DEFAULT_FOV_DEG = 70.0

PATHS = ("shake", "linear")

#: Samples per sensor px along each axis (the source is imaged at that many times the sensor's
#: resolution, then each pixel's samples are averaged: pixel-area integration) and the optics'
#: Gaussian blur, sensor px. Plain bilinear sampling at the sensor's resolution makes fine
#: texture flicker with the sub-pixel phase of the warp, which fires events that carry no motion.
OVERSAMPLE = 4
OPTICAL_BLUR = 0.5


def default_intrinsics(sensor_size: tuple[int, int], fov_deg: float = DEFAULT_FOV_DEG):
    """`(fx, fy, cx, cy)` px of a `(width, height)` sensor with square pixels, the principal
    point at the centre and a horizontal field of view of `fov_deg` degrees."""
    w, h = sensor_size
    f = 0.5 * w / math.tan(0.5 * math.radians(fov_deg))
    return (f, f, 0.5 * (w - 1), 0.5 * (h - 1))


def rotation_matrix(phi: np.ndarray) -> np.ndarray:
    """`[..., 3, 3]` rotation matrices of rotation vectors `phi` `[..., 3]` rad (Rodrigues)."""
    phi = np.asarray(phi, np.float64)
    angle = np.linalg.norm(phi, axis=-1)[..., None, None]
    k = np.zeros(phi.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -phi[..., 2], phi[..., 1], -phi[..., 0]
    k = k - np.swapaxes(k, -1, -2)
    safe = np.where(angle > 1e-12, angle, 1.0)
    a = np.where(angle > 1e-12, np.sin(safe) / safe, 1.0)
    b = np.where(angle > 1e-12, (1.0 - np.cos(safe)) / safe**2, 0.5)
    return np.eye(3) + a * k + b * (k @ k)


def rotated_points(points: np.ndarray, phi: np.ndarray, intrinsics) -> np.ndarray:
    """Where the content at `points` `[P, 2]` px of the mid-exposure view appears under the
    rotations `phi` `[M, 3]`: `[M, P, 2]` px."""
    fx, fy, cx, cy = intrinsics
    p = np.asarray(points, np.float64)
    b = np.stack([(p[:, 0] - cx) / fx, (p[:, 1] - cy) / fy, np.ones(len(p))], axis=-1)
    rb = np.einsum("mij,pj->mpi", rotation_matrix(phi), b)
    return np.stack([fx * rb[..., 0] / rb[..., 2] + cx, fy * rb[..., 1] / rb[..., 2] + cy], axis=-1)


def shake_angles(s: np.ndarray, amplitude_deg, path: str, seed: int) -> np.ndarray:
    """`[M, 3]` rotation vectors rad at normalised times `s` `[M]`, zero at `s = 1/2`.

    `"linear"`: a constant angular velocity. `"shake"`: per axis, three Fourier modes of 0.2 to
    2 cycles per exposure with random amplitudes and phases. Either is scaled so that the
    angle's range over the exposure (`s` in `[0, 1]`) is `amplitude_deg` `(pitch, yaw, roll)`.
    """
    rng = np.random.default_rng(seed)
    amp = np.radians(np.asarray(amplitude_deg, np.float64))
    dense = np.linspace(0.0, 1.0, 2001)
    out = np.zeros((len(s), 3))
    for axis in range(3):
        if path == "linear":
            f = lambda q: np.asarray(q, np.float64)  # noqa: E731
        else:
            freq = rng.uniform(0.2, 2.0, 3)
            weight = rng.uniform(0.3, 1.0, 3)
            phase = rng.uniform(0.0, 2.0 * np.pi, 3)
            f = lambda q, fr=freq, wt=weight, ph=phase: np.sum(  # noqa: E731
                wt * np.sin(2.0 * np.pi * fr * np.asarray(q)[..., None] + ph), axis=-1)
        span = np.ptp(f(dense))
        out[:, axis] = amp[axis] * (f(s) - f(0.5)) / max(span, 1e-12)
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class RotationSimulation:
    """A simulated exposure of a turning camera (see the module).

    Attributes:
        events: `Events`, t in s, over the exposure extended by `margin * T` each side.
        blurred: `[h, w]` float32 in [0, 1], the exposure integral (plus `frame_noise`).
        sharp: `[h, w]` float32, the sub-frame at mid-exposure.
        t_begin, t_end: the exposure, s.
        intrinsics: `(fx, fy, cx, cy)` px.
        times: `[M]` s, the sub-frame times (margins included).
        angles: `[M, 3]` rad, the content's rotation vector at those times (zero at mid).
        params: JSON-serialisable description.
    """

    events: Events
    blurred: np.ndarray
    sharp: np.ndarray
    t_begin: float
    t_end: float
    intrinsics: tuple[float, float, float, float]
    times: np.ndarray
    angles: np.ndarray
    params: dict
    _exposure_index: np.ndarray = dataclasses.field(repr=False)

    def displacement(self, point) -> np.ndarray:
        """`[M, 2]` px, the displacement of the content at `point` `(x, y)` px of the sharp
        frame at the sub-frame times, relative to mid-exposure."""
        p = np.asarray(point, np.float64).reshape(1, 2)
        return rotated_points(p, self.angles, self.intrinsics)[:, 0] - p

    def kernel_at(self, point) -> np.ndarray:
        """`[k, k]` float32, the true PSF at `point` (docs/contract.md convention)."""
        idx = self._exposure_index
        return rasterise_path_kernel(self.displacement(point)[idx], trapezoid_weights(len(idx) - 1))


def _sampling_maps(phi: np.ndarray, intrinsics, src_intrinsics, w: int, h: int, oversample: int):
    """`cv2.remap` maps of the sub-frame seen under `phi` `[3]`: the source px of each of the
    `oversample^2` samples per sensor px (`[oversample h, oversample w]`, sample centres spread
    evenly over the pixel's area)."""
    fx, fy, cx, cy = intrinsics
    sfx, sfy, scx, scy = src_intrinsics
    offs_x = (np.arange(w * oversample) + 0.5) / oversample - 0.5
    offs_y = (np.arange(h * oversample) + 0.5) / oversample - 0.5
    xs, ys = np.meshgrid(offs_x, offs_y)
    b = np.stack([(xs - cx) / fx, (ys - cy) / fy, np.ones_like(xs)], axis=-1)
    # Sensor px q at time t sees the mid-exposure bearing R(phi)^T K^-1 q.
    b0 = b @ rotation_matrix(phi)  # row vectors: (R^T b)^T = b^T R
    mx = sfx * b0[..., 0] / b0[..., 2] + scx
    my = sfy * b0[..., 1] / b0[..., 2] + scy
    return mx.astype(np.float32), my.astype(np.float32)


def simulate_rotation(
    image,
    *,
    sensor_size: tuple[int, int] = (346, 260),
    rotation_deg=(2.0, 2.0, 3.0),
    path: str = "shake",
    intrinsics=None,
    t_begin: float = 0.0,
    exposure: float = 0.04,
    margin: float = 0.25,
    subframe_step: float = 0.25,
    contrast_threshold: float = 0.2,
    threshold_sigma: float = 0.0,
    background_rate: float = 0.0,
    frame_noise: float | ApsNoise = 0.0,
    seed: int = 0,
) -> RotationSimulation:
    """Simulate one exposure of a camera turning about its optical centre.

    Args:
        image: source `[H, W]` (or `[H, W, 3]`, used as grey) in [0, 1], or a scikit-image
            sample name; it is resized to fill the virtual camera's view.
        sensor_size: `(width, height)` px.
        rotation_deg: range over the exposure of `(pitch, yaw, roll)`, degrees.
        path: `"shake"` (smooth random, `seed`) or `"linear"` (constant angular velocity).
        intrinsics: `(fx, fy, cx, cy)` px; `None` = `default_intrinsics(sensor_size)`.
        t_begin, exposure: the exposure, s.
        margin: events are simulated over the exposure extended by `margin * T` each side.
        subframe_step: largest motion of any pixel between sub-frames, px.
        contrast_threshold: `C`, log-intensity units (both polarities).
        threshold_sigma: per-pixel threshold mismatch (as `simulate`).
        background_rate: background activity, Hz per pixel (as `simulate`).
        frame_noise: sigma of Gaussian noise added to the blurred frame, or an `ApsNoise`.
        seed: seeds the path and every noise source.

    Returns:
        A `RotationSimulation`.
    """
    import cv2

    if path not in PATHS:
        raise InputError(f"simulate_rotation: path must be one of {', '.join(PATHS)}, got {path!r}")
    if not (isinstance(frame_noise, ApsNoise) or frame_noise >= 0):
        raise InputError(f"simulate_rotation: frame_noise must be >= 0 or an ApsNoise, got {frame_noise!r}")
    w, h = (int(v) for v in sensor_size)
    intr = tuple(float(v) for v in (intrinsics or default_intrinsics((w, h))))
    path_seed, *streams = np.random.SeedSequence(seed).spawn(4)
    rng_mismatch, rng_bg, rng_frame = (np.random.default_rng(q) for q in streams)

    # Sub-frame times: the frame's corners and edge midpoints move the most; grow the step
    # count until none moves more than `subframe_step` between sub-frames.
    probe = np.array([[x, y] for x in (0, (w - 1) / 2, w - 1) for y in (0, (h - 1) / 2, h - 1)])
    s_dense = np.linspace(-margin, 1.0 + margin, 4001)
    phi_dense = shake_angles(s_dense, rotation_deg, path, path_seed)
    pts = rotated_points(probe, phi_dense, intr)
    speed = np.max(np.hypot(*np.moveaxis(np.diff(pts, axis=0), -1, 0))) / (s_dense[1] - s_dense[0])
    n_exp = max(2, 2 * math.ceil(speed / subframe_step / 2.0))
    n_m = math.ceil(margin * n_exp - 1e-9)
    s_k = np.arange(-n_m, n_exp + n_m + 1) / n_exp
    phi = shake_angles(s_k, rotation_deg, path, path_seed)
    times = t_begin + s_k * exposure
    exp_idx = np.arange(n_m, n_m + n_exp + 1)

    # The virtual source camera: `OVERSAMPLE` times the focal length (its px are that much
    # smaller than the sensor's), a view holding every rotated view.
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], np.float64)
    fx, fy, cx, cy = intr
    b = np.stack([(corners[:, 0] - cx) / fx, (corners[:, 1] - cy) / fy, np.ones(4)], axis=-1)
    b0 = np.einsum("pi,mij->mpi", b, rotation_matrix(phi))
    reach_x = OVERSAMPLE * (np.max(np.abs(fx * b0[..., 0] / b0[..., 2])) + 3.0)
    reach_y = OVERSAMPLE * (np.max(np.abs(fy * b0[..., 1] / b0[..., 2])) + 3.0)
    src, desc = load_source(image)
    grey = luminance(src)
    need_w, need_h = int(math.ceil(2 * reach_x)) + 1, int(math.ceil(2 * reach_y)) + 1
    scale = max(need_w / grey.shape[1], need_h / grey.shape[0])
    size = (int(math.ceil(grey.shape[1] * scale)), int(math.ceil(grey.shape[0] * scale)))
    # Area averaging when shrinking (no aliasing), bicubic when enlarging.
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_CUBIC
    grey = np.clip(cv2.resize(grey, size, interpolation=interp), 0.0, 1.0)
    if OPTICAL_BLUR > 0:  # the optics, in source px
        grey = cv2.GaussianBlur(grey, (0, 0), OPTICAL_BLUR * OVERSAMPLE)
    grey = grey.astype(np.float32)
    src_intr = (OVERSAMPLE * fx, OVERSAMPLE * fy, 0.5 * (size[0] - 1), 0.5 * (size[1] - 1))

    def frame(phi_k):
        mx, my = _sampling_maps(phi_k, intr, src_intr, w, h, OVERSAMPLE)
        samples = cv2.remap(grey, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        # Pixel-area integration: the mean of each pixel's samples.
        return samples.reshape(h, OVERSAMPLE, w, OVERSAMPLE).mean(axis=(1, 3), dtype=np.float64)

    wts = trapezoid_weights(n_exp)
    cp, cn = mismatched_thresholds(rng_mismatch, threshold_sigma, contrast_threshold,
                                    contrast_threshold, w * h)
    first = frame(phi[0])
    sim = Esim(np.log(first + LOG_EPS), times[0], cp, cn, 0.0)
    blurred = np.zeros((h, w))
    sharp = None
    parts = []
    for k in range(len(times)):
        f = first if k == 0 else frame(phi[k])
        if k:
            parts.append(sim.step(np.log(f + LOG_EPS), times[k]))
        if n_m <= k <= n_m + n_exp:
            blurred += wts[k - n_m] * f
        if k == n_m + n_exp // 2:
            sharp = f
    pix = np.concatenate([q[0] for q in parts])
    ev_t = np.concatenate([q[1] for q in parts])
    ev_p = np.concatenate([q[2] for q in parts])
    n_signal = len(ev_t)
    if background_rate > 0:
        nb = int(rng_bg.poisson(background_rate * w * h * (times[-1] - times[0])))
        pix = np.concatenate([pix, rng_bg.integers(0, w * h, nb)])
        ev_t = np.concatenate([ev_t, rng_bg.uniform(times[0], times[-1], nb)])
        ev_p = np.concatenate([ev_p, rng_bg.choice(np.array([-1, 1], np.int8), nb)])
        order = np.argsort(ev_t, kind="stable")
        pix, ev_t, ev_p = pix[order], ev_t[order], ev_p[order]
    events = Events((pix % w).astype(np.int32), (pix // w).astype(np.int32), ev_t, ev_p, (w, h),
                    source="simulate_rotation")
    blurred = frame_noise_model(frame_noise, blurred.shape, rng_frame)(blurred)
    params: dict[str, Any] = {
        "source": desc, "sensor_size": [w, h], "rotation_deg": [float(v) for v in rotation_deg],
        "path": path, "intrinsics": list(intr), "t_begin": float(t_begin),
        "t_end": float(t_begin + exposure), "exposure": float(exposure), "margin": float(margin),
        "subframe_step": float(subframe_step), "contrast_threshold": float(contrast_threshold),
        "threshold_sigma": float(threshold_sigma), "background_rate": float(background_rate),
        "frame_noise": describe_frame_noise(frame_noise), "seed": int(seed), "n_subframes": int(len(times)),
        "n_events": int(len(events)), "n_signal_events": int(n_signal),
    }
    return RotationSimulation(
        events=events, blurred=np.clip(blurred, 0.0, 1.0).astype(np.float32),
        sharp=sharp.astype(np.float32), t_begin=float(t_begin), t_end=float(t_begin + exposure),
        intrinsics=intr, times=times, angles=phi, params=params, _exposure_index=exp_idx,
    )
