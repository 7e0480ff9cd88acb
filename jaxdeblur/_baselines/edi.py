"""Event-based Double Integral (EDI), Pan et al., CVPR 2019: the paper's event-based baseline.

Model: each pixel's log intensity at time `t` is `log L(t_ref) + c E(t)`, with `E(t)` the signed
event count between `t_ref` and `t` and `c` the contrast threshold. The blurred frame is the
exposure mean of `L(t)`, so `B = L(t_ref) * mean_t exp(c E(t))` and
`L(t_ref) = B / mean_t exp(c E(t))`. The unknown `c` is chosen per frame by a 1-D search
minimising an image-sharpness energy.

Which energy: every `c` fits the blur model exactly, so `c` can only come from an image prior.
Pan et al.'s total variation plus edge agreement with the events picks the smallest candidate
on every simulated scene (total variation grows with `c` because the
restored texture is sharper, and the edge agreement barely changes), i.e. no deblurring. The
scale-invariant normalised sparsity of the gradient, `||grad L||_1 / ||grad L||_2` (Krishnan,
Tay and Fergus, CVPR 2011), falls as the frame sharpens without rewarding mere amplification;
it is what `edi` minimises. Pass `thresholds=[c]` to fix `c` (e.g. a sensor's known threshold).
"""

import jax
import jax.numpy as jnp
import numpy as np

from .._custom_types import Array, Float
from .._events import Events
from .._errors import InputError

_EPS = 1e-3  # intensity offset inside log/exp, as for the simulator's log(I + eps)


def signed_event_counts(
    events: Events, t_begin: float, t_end: float, t_ref: float, n_samples: int
) -> np.ndarray:
    """`E(t_j)` per pixel at `n_samples` midpoint times of the exposure.

    Returns `[n_samples, height, width]` float32: the sum of polarities of events in
    `[t_ref, t_j)` when `t_j > t_ref`, minus the sum over `[t_j, t_ref)` when `t_j < t_ref`.
    """
    w, h = events.sensor_size
    sel = events.time_slice(t_begin, t_end)
    samples = t_begin + (np.arange(n_samples) + 0.5) * (t_end - t_begin) / n_samples
    edges = np.append(samples, t_ref)
    order = np.argsort(edges, kind="stable")
    # An event is before sorted edge i iff fewer than i+1 edges are <= its time, so one
    # scatter into "number of edges <= t" slots and a cumulative sum give, per pixel, the
    # signed count of events before every edge.
    slot = np.searchsorted(edges[order], sel.t, side="right")
    counts = np.zeros((len(edges) + 1, h, w), np.float32)
    np.add.at(counts, (slot, sel.y, sel.x), sel.p.astype(np.float32))
    before_sorted = np.cumsum(counts, axis=0)[: len(edges)]
    before = np.empty_like(before_sorted)
    before[order] = before_sorted
    return before[:n_samples] - before[n_samples]


def _normalised_sparsity(img: Float[Array, "h w"]) -> Float[Array, ""]:
    g = jnp.concatenate([jnp.abs(jnp.diff(img, axis=0)).ravel(), jnp.abs(jnp.diff(img, axis=1)).ravel()])
    return jnp.sum(g) / jnp.sqrt(jnp.sum(g * g) + 1e-12)


def _latent(blurred: Float[Array, "h w"], counts: Float[Array, "m h w"], c) -> Float[Array, "h w"]:
    # log-mean-exp keeps large event counts finite
    log_mean = jax.nn.logsumexp(c * counts, axis=0) - jnp.log(counts.shape[0])
    return jnp.clip((blurred + _EPS) * jnp.exp(-log_mean) - _EPS, 0.0, 1.0)


@jax.jit
def edi_restore(
    blurred: Float[Array, "h w"], counts: Float[Array, "m h w"], thresholds: Float[Array, " c"]
) -> tuple[Float[Array, "h w"], Float[Array, ""], Float[Array, " c"]]:
    """EDI latent image for the best of several contrast thresholds.

    Args:
        blurred: `[h, w]` grey frame in `[0, 1]`.
        counts: `[m, h, w]` signed event counts `E(t_j)` (see `signed_event_counts`).
        thresholds: `[c]` candidate contrast thresholds (log-intensity units).

    Returns:
        The latent image at `t_ref` in `[0, 1]`, the chosen threshold, and the energy per
        candidate.
    """
    energies = jax.lax.map(lambda c: _normalised_sparsity(_latent(blurred, counts, c)), thresholds)
    best = thresholds[jnp.argmin(energies)]
    return _latent(blurred, counts, best), best, energies


def edi(
    events: Events,
    frame: np.ndarray,
    t_begin: float,
    t_end: float,
    *,
    thresholds: np.ndarray | None = None,
    n_samples: int = 64,
) -> tuple[np.ndarray, float]:
    """Deblur `frame` with EDI; returns the latent image at mid-exposure and the chosen `c`.

    Args:
        events: the events of the sensor (t in s); those inside `[t_begin, t_end)` are used.
        frame: `[h, w]` or `[h, w, 3]` float in `[0, 1]`, the sensor's size. Colour frames use
            one event model for all channels.
        t_begin, t_end: exposure, s.
        thresholds: candidate contrast thresholds (default 41 values in `[0.1, 0.5]`).
        n_samples: time samples of the exposure integral.
    """
    frame = np.asarray(frame, np.float32)
    if frame.shape[:2] != (events.height, events.width):
        raise InputError(
            f"EDI: frame is {frame.shape[1]}x{frame.shape[0]} but the sensor is "
            f"{events.width}x{events.height}"
        )
    if not t_end > t_begin:
        raise InputError(f"EDI: exposure end {t_end} must be after its begin {t_begin}")
    t_ref = 0.5 * (t_begin + t_end)
    counts = jnp.asarray(signed_event_counts(events, t_begin, t_end, t_ref, n_samples))
    if thresholds is None:
        thresholds = np.linspace(0.1, 0.5, 41)
    grey = frame if frame.ndim == 2 else frame.mean(axis=2)
    _, c, _ = edi_restore(jnp.asarray(grey), counts, jnp.asarray(thresholds, jnp.float32))
    channels = frame[..., None] if frame.ndim == 2 else frame
    out = jnp.stack([_latent(jnp.asarray(channels[..., k]), counts, c) for k in range(channels.shape[2])], axis=2)
    out = np.asarray(out, np.float32)
    return (out[..., 0] if frame.ndim == 2 else out), float(c)
