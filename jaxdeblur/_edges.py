"""Where the events place the sharp frame's edges: an edge map for Cho's event edge prior.

The events of the exposure, each moved back along the estimated trajectory to mid-exposure,
pile up on the sharp frame's edges (the image of warped events that contrast maximisation
sharpens). Their count image, smoothed and scaled to `[0, 1]`, is the edge map that
`Cho(edge_prior=...)` uses (docs/algorithms.md#event-edge-prior).
"""

import numpy as np

from ._errors import InputError
from ._events import Events

#: The share of the exposure, centred on mid-exposure, whose events make the map: events far
#: from mid-exposure carry the trajectory's error furthest.
EDGE_FRACTION = 0.5
#: Gaussian smoothing of the count image, px (the warp's sub-pixel error and the kernel's).
EDGE_SIGMA = 1.0
#: The count image's quantile that maps to 1 (the map saturates on the strongest edges).
EDGE_QUANTILE = 0.95


def event_edge_map(
    events: Events, times: np.ndarray, displacements: np.ndarray, t_begin: float, t_end: float,
    *, fraction: float = EDGE_FRACTION, sigma: float = EDGE_SIGMA, quantile: float = EDGE_QUANTILE,
) -> np.ndarray:
    """`[h, w]` float32 edge map in `[0, 1]` of the sensor's frame at mid-exposure.

    Arguments:
        events: the packet holding the exposure (t in s).
        times: `[M]` s, increasing; displacements: `[M, 2]` px, the content's displacement
            `(dx, dy)` relative to mid-exposure at those times (`KernelEstimate.trajectory`).
        t_begin, t_end: the exposure, s.
        fraction: the share of the exposure around mid-exposure whose events are used.
        sigma: Gaussian smoothing, px.
        quantile: the quantile of the smoothed counts (over pixels with any count) that maps
            to 1; counts above it are clipped.

    Returns:
        `E = min(c / q, 1)`, `c` the smoothed count image of the warped events (polarity
        ignored), `q` its `quantile`; all zeros when no event falls on the frame.
    """
    import scipy.ndimage

    times, d = np.asarray(times, np.float64), np.asarray(displacements, np.float64)
    if times.ndim != 1 or d.shape != (len(times), 2) or len(times) < 1:
        raise InputError(f"event_edge_map: times [M] and displacements [M, 2], got {times.shape}, {d.shape}")
    if not 0.0 < fraction <= 1.0:
        raise InputError(f"event_edge_map: fraction must be in (0, 1], got {fraction}")
    w, h = events.sensor_size
    mid, half = 0.5 * (t_begin + t_end), 0.5 * fraction * (t_end - t_begin)
    sl = events.time_slice(mid - half, mid + half)
    t = np.asarray(sl.t, np.float64)
    x = np.asarray(sl.x, np.float64) - np.interp(t, times, d[:, 0])
    y = np.asarray(sl.y, np.float64) - np.interp(t, times, d[:, 1])
    counts = np.zeros(h * w)
    # Bilinear splat: sub-pixel positions keep the edges as sharp as the warp is.
    x0, y0 = np.floor(x).astype(np.intp), np.floor(y).astype(np.intp)
    fx, fy = x - x0, y - y0
    for dy, wy in ((0, 1.0 - fy), (1, fy)):
        for dx, wx in ((0, 1.0 - fx), (1, fx)):
            xi, yi = x0 + dx, y0 + dy
            inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
            counts += np.bincount(yi[inside] * w + xi[inside], (wy * wx)[inside], minlength=h * w)
    c = scipy.ndimage.gaussian_filter(counts.reshape(h, w), sigma)
    positive = c[c > 1e-6]
    if positive.size == 0:
        return np.zeros((h, w), np.float32)
    return np.minimum(c / np.quantile(positive, quantile), 1.0).astype(np.float32)
