"""Windows of an exposure (paper section 3.1.2) packed for one compiled program.

`N` timestamps `t_i = t_begin + (i + 1/2) D`, `D = (t_end - t_begin) / N` (eqs. 3 and 4);
window `i` holds the events with `t_i - T/2 <= t < t_i + T/2`, `T = window_length * D`. With
`window_length > 1` windows overlap and the first and last reach past the exposure (events
there are used when the packet has them).

Event counts differ per window and per frame. Every window is padded to one length `L`, taken
from a small set of bucket lengths (`2^k` and `3 * 2^(k-1)`, so at most a third is padding),
so frames whose largest window falls in the same bucket reuse one compiled program. Padding
has polarity 0, so it votes nothing. An optional cap bounds the per-window cost: a window with
more events keeps a seeded uniform random subset of them (the same seed gives the same subset
on every run).

This is host-side numpy: it runs once per frame, before the jitted core.
"""

import equinox as eqx
import numpy as np

from ._custom_types import Float, Int
from ._errors import InputError
from ._events import Events

MIN_BUCKET = 256


def window_times(t_begin: float, t_end: float, n_windows: int) -> Float[np.ndarray, " n"]:
    """Window centres `t_i = t_begin + (i + 1/2) D` in s (float64), eq. 4."""
    d = (float(t_end) - float(t_begin)) / n_windows
    return float(t_begin) + (np.arange(n_windows, dtype=np.float64) + 0.5) * d


def _next_bucket(length: int) -> int:
    # From a power of two this walks 256, 384, 512, 768, 1024, ...
    return length * 3 // 2 if length & (length - 1) == 0 else length * 4 // 3


def bucket_length(n: int, *, min_length: int = MIN_BUCKET, down: bool = False) -> int:
    """Bucket length for `n` events: the smallest bucket `>= n` (or with `down`, the largest
    `<= n`), buckets being powers of two and 1.5 times them, at least `min_length` (a power of
    two)."""
    n = max(int(n), 1)
    length = int(min_length)
    while length < n:
        nxt = _next_bucket(length)
        if down and nxt > n:
            return length
        length = nxt
    return length


class Windows(eqx.Module):
    """Events of `N` windows, padded to a common bucket length `L`.

    Attributes:
        x, y: `[N, L]` float32 event position, px (column, row; integer valued).
        s: `[N, L]` float32 normalised time `(t - t_i) / T`, in `[-1/2, 1/2)`.
        p: `[N, L]` float32 polarity `+1/-1`; 0 marks padding.
        count: `[N]` int32 valid events per window (after the cap).
        sensor_size: `(width, height)` px, static.
    """

    x: Float[np.ndarray, "n l"]
    y: Float[np.ndarray, "n l"]
    s: Float[np.ndarray, "n l"]
    p: Float[np.ndarray, "n l"]
    count: Int[np.ndarray, " n"]
    sensor_size: tuple[int, int] = eqx.field(static=True)

    @property
    def n_windows(self) -> int:
        return int(self.x.shape[0])

    @property
    def length(self) -> int:
        return int(self.x.shape[1])


def pad_windows(windows: Windows, length: int) -> Windows:
    """`windows` zero-padded (polarity 0: no votes) to `length` events per window (unchanged
    when already that long or longer)."""
    extra = int(length) - windows.length
    if extra <= 0:
        return windows
    pad = lambda a: np.pad(np.asarray(a), ((0, 0), (0, extra)))  # noqa: E731
    return Windows(x=pad(windows.x), y=pad(windows.y), s=pad(windows.s), p=pad(windows.p),
                   count=windows.count, sensor_size=windows.sensor_size)


class WindowInfo(eqx.Module):
    """Host-side facts about the windows of one frame (float64 times).

    Attributes:
        times: `[N]` window centres `t_i`, s.
        length: window length `T`, s.
        spacing: timestamp spacing `D`, s.
        available: `[N]` events found in each window, before the cap.
    """

    times: Float[np.ndarray, " n"]
    length: float
    spacing: float
    available: Int[np.ndarray, " n"]


def _window_bounds(events, t_begin: float, t_end: float, n_windows: int, window_length: float):
    """`(times, spacing, length, lo, hi)`: window centres `[N]` s, spacing `D` and length `T` s,
    and each window's first and one-past-last event index `[N]`."""
    times = window_times(t_begin, t_end, n_windows)
    spacing = (t_end - t_begin) / n_windows
    length = window_length * spacing
    lo = np.searchsorted(events.t, times - 0.5 * length, side="left")
    hi = np.searchsorted(events.t, times + 0.5 * length, side="left")
    return times, spacing, length, lo, hi


def _window_cap(available: np.ndarray, max_events: int | None, min_length: int, round_down: bool):
    """Most events kept per window (`None`: all), from the windows' counts `available`."""
    if not round_down:
        return max_events
    most = int(available.max()) if max_events is None else min(int(available.max()), max_events)
    return bucket_length(most, min_length=min_length, down=True)


def padded_length(events: Events, t_begin: float, t_end: float, *, n_windows: int,
                  window_length: float = 1.0, max_events: int | None = None,
                  min_length: int = MIN_BUCKET, round_down: bool = False) -> int:
    """The `L` that `make_windows` with the same arguments pads to, from the window counts
    alone (no events are gathered); arguments assumed valid."""
    *_, lo, hi = _window_bounds(events, float(t_begin), float(t_end), n_windows, float(window_length))
    available = (hi - lo).astype(np.int64)
    cap = _window_cap(available, max_events, min_length, round_down)
    most = int(available.max()) if cap is None else min(int(available.max()), cap)
    return bucket_length(most, min_length=min_length)


def make_windows(
    events: Events,
    t_begin: float,
    t_end: float,
    *,
    n_windows: int,
    window_length: float = 1.0,
    max_events: int | None = None,
    seed: int = 0,
    min_length: int = MIN_BUCKET,
    round_down: bool = False,
) -> tuple[Windows, WindowInfo]:
    """Slice `events` into `n_windows` windows of the exposure `[t_begin, t_end]` (s).

    Arguments:
        events: the event packet (its `t` in s, sorted).
        t_begin, t_end: exposure, s.
        n_windows: `N`.
        window_length: `T / D` (1 = adjacent windows that tile the exposure).
        max_events: optional cap on events per window (seeded uniform subsample).
        seed: seed of the subsample.
        min_length: smallest bucket length.
        round_down: pad to the largest bucket at most the busiest window's count, and
            subsample (seeded) the windows above it, instead of padding up to the next bucket:
            windows' counts differ (up to 3x along a spiral), so rounding up pads the batch with
            up to twice the real events, all of which cost as much as real ones.

    Returns:
        `(windows, info)`: the padded arrays for the jitted core and the host-side times.
    """
    t_begin = float(t_begin)
    t_end = float(t_end)
    if not np.isfinite(t_begin) or not np.isfinite(t_end) or t_end <= t_begin:
        raise InputError(f"exposure must have t_end > t_begin, got [{t_begin}, {t_end}] s")
    if n_windows < 1:
        raise InputError(f"n_windows must be at least 1, got {n_windows}")
    window_length = float(window_length)
    if not window_length > 0:
        raise InputError(f"window_length must be positive, got {window_length}")
    if max_events is not None and max_events < 1:
        raise InputError(f"max_events must be at least 1 or None, got {max_events}")

    times, spacing, length, lo, hi = _window_bounds(events, t_begin, t_end, n_windows, window_length)
    available = (hi - lo).astype(np.int64)
    rng = np.random.default_rng(seed)
    cap = _window_cap(available, max_events, min_length, round_down)
    picks = []
    for i in range(n_windows):
        idx = np.arange(lo[i], hi[i])
        if cap is not None and idx.size > cap:
            idx = np.sort(rng.choice(idx, size=cap, replace=False))
        picks.append(idx)
    count = np.array([len(ix) for ix in picks], dtype=np.int32)
    L = bucket_length(int(count.max()), min_length=min_length)

    x = np.zeros((n_windows, L), np.float32)
    y = np.zeros((n_windows, L), np.float32)
    s = np.zeros((n_windows, L), np.float32)
    p = np.zeros((n_windows, L), np.float32)
    for i, idx in enumerate(picks):
        k = idx.size
        x[i, :k] = events.x[idx]
        y[i, :k] = events.y[idx]
        # Relative time in float64 first, then float32 (absolute times do not fit float32; docs/contract.md#1-conventions).
        s[i, :k] = (events.t[idx] - times[i]) / length
        p[i, :k] = events.p[idx]
    windows = Windows(x=x, y=y, s=s, p=p, count=count, sensor_size=tuple(events.sensor_size))
    info = WindowInfo(times=times, length=length, spacing=spacing, available=available)
    return windows, info
