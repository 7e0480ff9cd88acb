"""The photoreceptor's lag: what a band-limited pixel does to event times, and its correction.

A DVS pixel low-pass filters its log intensity (a first-order photoreceptor whose cut-off falls
in darker pixels). When an edge passes, the filtered value approaches the new level
exponentially and the pixel fires a run of events as it crosses one threshold after another:
the first soon after the edge, each later one later still (the `k`-th at `-tau ln(1 - k C /
step)` after it). Warped as if it had fired when the edge passed, every late event of a run
lands behind the edge along the motion, by an amount that grows with the speed; on a path that
turns, the windows' velocities then belong to earlier times and the kernel has the wrong shape
(docs/algorithms.md#pixel-lag).

- `run_start_events`: every event of a run takes its run's first event's time, moved earlier by
  `RUN_SHIFT` (the first crossing's own lag): the times of the edges that fired the runs. For
  pixels that lag (`KernelConfig(pixel_lag="correct")`); on an ideal pixel's events it does harm,
  since their runs are the passing edge's own profile.
- `interval_growth`: the fraction of successive intervals inside runs that grow, reported as a
  hint: a low-pass pixel's intervals grow (0.60 to 0.74 from eventcv's pixel at 30 to 200 Hz),
  an ideal pixel's about half of the time on some scenes and up to 0.71 on others, so it cannot
  tell the two apart on its own (docs/calibration.md#pixel-lag).
"""

import numpy as np

from ._events import Events, pixel_order

RUN_GAP = 1e-3  # s: longest interval between two events of one pixel and polarity in one run
RUN_SHIFT = 0.4e-3  # s: the first event of a run after the edge that fired it
LAG_MODES = ("off", "correct")


def _runs(events: Events, gap: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`(order, times, starts)`: the events in pixel-polarity-time order (`order` indexes the
    packet), their times (s, float64) and whether each starts a run (its pixel and polarity's
    previous event more than `gap` s before it, or none)."""
    order, keys, times = pixel_order(events.x, events.y, events.t, events.p, events.sensor_size[0])
    starts = np.r_[True, (keys[1:] != keys[:-1]) | (np.diff(times) > gap)]
    return order, times, starts


def interval_growth(events: Events, gap: float = RUN_GAP) -> float:
    """The fraction of successive intervals inside runs (`gap`) of `events` that grow; NaN
    without two intervals in one run."""
    _, times, starts = _runs(events, gap)
    dt = np.diff(times)
    in_run = ~starts[1:]  # interval i joins events i and i + 1 of one run
    both = in_run[:-1] & in_run[1:]
    if not np.any(both):
        return float("nan")
    return float(np.mean(dt[1:][both] > dt[:-1][both]))


def run_start_events(events: Events, gap: float = RUN_GAP, shift: float = RUN_SHIFT) -> Events:
    """`events` with every event's time replaced by its run's first event's time minus
    `shift` s (runs: `gap`), re-sorted by time (stable)."""
    order, times, starts = _runs(events, gap)
    first = np.maximum.accumulate(np.where(starts, np.arange(len(times)), 0))
    t = np.empty_like(times)
    t[order] = times[first] - shift
    return events.retimed(t)


def exposure_run_starts(events: Events, t_begin: float, t_end: float) -> Events:
    """The events within one exposure of `[t_begin, t_end]` (s; all the windows read) through
    `run_start_events`."""
    span = t_end - t_begin
    return run_start_events(events.time_slice(t_begin - span, t_end + span))


def lag_corrected(events: Events, t_begin: float, t_end: float) -> tuple[Events, dict]:
    """`(events, report)` for the exposure `[t_begin, t_end]` (s): `exposure_run_starts`, and
    `report` with the mode and the exposure's `interval_growth` as recorded."""
    growth = interval_growth(events.time_slice(t_begin, t_end))
    return exposure_run_starts(events, t_begin, t_end), {"mode": "correct", "interval_growth": growth}
