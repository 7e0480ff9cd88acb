"""Frame fusion (paper section 3.3): align restored neighbouring frames to a reference, average.

Three stages, one module each:

- **inter-frame motion** from the events (`jaxdeblur._interframe`: `interframe_motion`,
  `interframe_shift`, `InterframeMotion`): the content displacement between two frames'
  mid-exposures, by contrast maximisation over the events between them;
- **alignment with its quality gate** (`jaxdeblur._align`: `fuse`, `FusionConfig`,
  `FusionResult`, `NeighbourReport`): SIFT matched around the event prediction, RANSAC
  homography, ECC refinement, the gate, the weighted per-pixel average;
- **the loop over a sequence** (this module): `sequence_shifts` and `neighbour_shift` compose
  consecutive inter-frame motions, `fuse_frame` fuses one frame of a rolling window of restored
  frames (the streaming entry `jaxdeblur.pipeline` calls), `fuse_sequence` every frame.

This module re-exposes the names of the other two, so `jaxdeblur.fusion` is the one place
users import fusion from. Host-side orchestration; the event part calls the jitted
kernel-estimation core.
"""

import dataclasses
from collections.abc import Sequence

import numpy as np

from ._align import (
    FusionConfig as FusionConfig,
    FusionResult as FusionResult,
    NeighbourReport as NeighbourReport,
    apply_homography as apply_homography,
    fuse as fuse,
)
from ._errors import InputError
from ._estimate import KernelConfig
from ._events import Events
from ._interframe import (
    DEFAULT_WINDOW_DURATION as DEFAULT_WINDOW_DURATION,
    InterframeMotion as InterframeMotion,
    interframe_motion as interframe_motion,
    interframe_shift as interframe_shift,
)


def sequence_shifts(
    events: Events,
    mid_times: Sequence[float],
    *,
    config: KernelConfig | None = None,
    window_duration: float | None = None,
) -> list[InterframeMotion]:
    """Inter-frame motion between consecutive mid-exposure times (`len(mid_times) - 1`
    estimates); `neighbour_shift` composes them. A pair the events do not cover (no events
    between the two times, or outside the packet) gets None instead of an estimate."""
    t = [float(v) for v in mid_times]
    out: list[InterframeMotion | None] = []
    for a, b in zip(t[:-1], t[1:]):
        try:
            out.append(interframe_motion(events, a, b, config=config, window_duration=window_duration))
        except InputError:
            out.append(None)
    return out


def neighbour_shift(
    consecutive: Sequence[InterframeMotion | None], j: int, i: int
) -> tuple[float, float] | None:
    """Content displacement from frame `j`'s mid-exposure to frame `i`'s, summed from the
    consecutive estimates of `sequence_shifts` (`consecutive[m]`: frame `m` -> `m + 1`);
    None if a pair on the way has no estimate."""
    total = np.zeros(2)
    lo, hi = min(i, j), max(i, j)
    for m in range(lo, hi):
        if consecutive[m] is None:
            return None
        total += np.asarray(consecutive[m].shift)
    total = total if j < i else -total
    return (float(total[0]), float(total[1]))


def pair_motion(
    events: Events,
    t_a: float,
    t_b: float,
    motions: dict | None,
    config: KernelConfig | None,
    window_duration: float | None,
) -> InterframeMotion | None:
    """Cached `interframe_motion` from `t_a` to `t_b` (s, mid-exposure times), None where the
    events do not cover the pair. `motions` is the cache, keyed by `(t_a, t_b)` (None: no
    cache); the key is the pair of times, so it is shared by calls that see different slices
    of one recording (the streaming loop of `jaxdeblur.pipeline` fills it ahead of
    `fuse_frame`)."""
    key = (float(t_a), float(t_b))
    if motions is not None and key in motions:
        return motions[key]
    try:
        m = interframe_motion(events, t_a, t_b, config=config, window_duration=window_duration)
    except InputError:
        m = None
    if motions is not None:
        motions[key] = m
    return m


def _check_frames(name: str, images, mid_times, k: int, index: int | None = None) -> int:
    """The number of frames, after checking the arguments `fuse_frame` and `fuse_sequence`
    share (and `index`, where given); `InputError` naming `name` otherwise."""
    n = len(images)
    if len(mid_times) != n:
        raise InputError(f"{name}: {n} images but {len(mid_times)} mid-exposure times")
    if index is not None and not 0 <= int(index) < n:
        raise InputError(f"{name}: index {index} is outside the {n} frames")
    if k < 0:
        raise InputError(f"{name}: k must be >= 0, got {k}")
    return n


def fuse_frame(
    index: int,
    images: Sequence,
    mid_times: Sequence[float],
    events: Events,
    *,
    k: int = 1,
    config: KernelConfig | None = None,
    window_duration: float | None = None,
    skip: Sequence[bool] | None = None,
    frame_scale: float = 1.0,
    motions: dict | None = None,
    frame_offset: int = 0,
    fuse_config: FusionConfig = FusionConfig(),
) -> FusionResult:
    """Fuse the `k` neighbours on each side onto frame `index` of a window of restored frames
    (the per-frame entry of a streaming loop; `fuse_sequence` is this for every frame).

    Only the frames `index - k .. index + k` of `images` (those that exist) and the events
    between their mid-exposures are used, so a rolling window of frames gives the same result
    as the whole sequence provided `events` covers the window's frames from the first one's
    exposure start to the last one's exposure end (`interframe_motion` pads each pair's span
    by one window, under half an exposure, where the events reach; with less, the pads and so
    the shifts can differ).

    Args:
        index: position of the reference frame in `images`.
        images: restored frames in time order, one shape (a window of a recording, or all).
        mid_times: their mid-exposure times, s (event clock).
        events: the packet covering them (see above).
        k: neighbours per side (`--fuse K`).
        config, window_duration: of the inter-frame motion estimate (`interframe_motion`).
        skip: per frame of `images`, True to keep it out as a neighbour (e.g. frames passed
            through undeblurred); the reference is fused onto whatever its flag.
        frame_scale: frame px per event px (hybrid rigs); the event shifts are scaled by it.
        motions: a dict to cache the consecutive inter-frame estimates in, keyed by the pair
            of mid-exposure times `(t_m, t_{m+1})` (value: `InterframeMotion`, or None where
            the events do not cover the pair). Pass the same dict to every call of a streaming
            loop so each pair is estimated once; delete keys older than the window to bound it.
        frame_offset: added to the positions in `neighbour_frames` (the recording's frame
            number of `images[0]`).
        fuse_config: the alignment and gate settings passed to `fuse` (`FusionConfig`).

    Returns:
        A `FusionResult`; `neighbour_frames` are the neighbours passed to `fuse` (plus
        `frame_offset`), in order `index - k .. index - 1, index + 1 .. index + k`: those that
        exist, are not skipped and are connected to the reference by events.
    """
    n = _check_frames("fuse_frame", images, mid_times, k, index)
    i = int(index)
    skip = [False] * n if skip is None else [bool(v) for v in skip]
    if len(skip) != n:
        raise InputError(f"fuse_frame: {n} images but {len(skip)} skip flags")
    t = [float(v) for v in mid_times]
    motions = {} if motions is None else motions
    lo, hi = max(0, i - k), min(n - 1, i + k)
    steps = [None] * max(n - 1, 0)
    for m in range(lo, hi):
        steps[m] = pair_motion(events, t[m], t[m + 1], motions, config, window_duration)
    js = [j for j in range(lo, hi + 1) if j != i and not skip[j]]
    # Neighbours the events cannot connect to frame i are left out.
    js = [j for j in js if neighbour_shift(steps, j, i) is not None]
    shifts = [tuple(frame_scale * np.asarray(neighbour_shift(steps, j, i))) for j in js]
    res = fuse(images[i], [images[j] for j in js], shifts, config=fuse_config)
    return dataclasses.replace(res, neighbour_frames=tuple(j + int(frame_offset) for j in js))


def fuse_sequence(
    images: Sequence,
    mid_times: Sequence[float],
    events: Events,
    *,
    k: int = 1,
    config: KernelConfig | None = None,
    window_duration: float | None = None,
    skip: Sequence[bool] | None = None,
    frame_scale: float = 1.0,
    fuse_config: FusionConfig = FusionConfig(),
) -> list[FusionResult]:
    """Fuse the `k` neighbours on each side onto every frame of a restored sequence
    (`fuse_frame` for every frame, each consecutive pair's motion estimated once).

    Args:
        images: restored frames, in time order, one shape.
        mid_times: `[n]` mid-exposure times, s (event clock).
        events: the packet covering `mid_times[0]` to `mid_times[-1]` (and ideally the first
            frame's exposure start to the last one's end: see `fuse_frame`).
        k: neighbours per side (`--fuse K`).
        config, window_duration: of the inter-frame motion estimate (`interframe_motion`).
        skip: per frame, True to keep it out of every fusion as a neighbour (e.g. frames
            passed through undeblurred); it is still fused onto as a reference.
        frame_scale: frame px per event px (hybrid rigs); the event shifts are scaled by it.
        fuse_config: the alignment and gate settings passed to `fuse` (`FusionConfig`).

    Returns:
        One `FusionResult` per frame; its `neighbour_frames` are the frames passed as
        neighbours, in order `i - k .. i - 1, i + 1 .. i + k` (those that exist, are not
        skipped and are connected to frame `i` by events), and `neighbours[m]` reports on
        `neighbour_frames[m]`.
    """
    n = _check_frames("fuse_sequence", images, mid_times, k)
    motions: dict = {}
    return [
        fuse_frame(i, images, mid_times, events, k=k, config=config,
                   window_duration=window_duration, skip=skip, frame_scale=frame_scale,
                   motions=motions, fuse_config=fuse_config)
        for i in range(n)
    ]
