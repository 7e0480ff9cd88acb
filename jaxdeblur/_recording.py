"""Recordings (events + frames with exposure times) read frame by frame, in bounded memory.

`open_recording(path)` reads only what locates the frames (their exposure times and shape);
`Recording.iter_frames()` then yields each frame with the events of its exposure, read on
demand, so resident memory holds a few frames' events whatever the file's length.

Formats:

- `.aedat4` (iniVation DV, read through the `aedat` decoder; written by `write_recording` /
  `RecordingWriter` through dv-processing, an optional extra). The decoder is a forward iterator
  over packets and cannot seek or skip, so opening makes one pass that keeps only the frame
  headers (pixels and events are dropped as they are decoded), and each `iter_frames` makes
  one more forward pass, holding a rolling buffer of the event packets that can still overlap
  a frame not yet yielded. `events_between` re-scans from the start.
- `.h5` / `.hdf5`, the layout below (written by `write_recording` / `RecordingWriter`). Event
  slices are found by binary search on the sorted `events/t`; images are read one at a time.

HDF5 recording layout (a DSEC event file, so `read_events` reads its events, plus `frames/`):

| dataset / attribute | shape, dtype | meaning |
|---|---|---|
| `events/x`, `events/y` | `[n]` uint16 | column, row, px |
| `events/t` | `[n]` int64, attr `time_unit="us"` | time, us, relative to `t_offset`, sorted |
| `events/p` | `[n]` uint8 | polarity 0/1 |
| `t_offset` | scalar int64 | us added to `events/t` and to the `frames/*_us` times |
| `ms_to_idx` | `[m]` uint64 | DSEC index: first event with `t >= k` ms (relative) |
| `frames/images` | `[f, h, w]` or `[f, h, w, 3]` uint8, uint16 or float32 in [0, 1] | frames (RGB for 3 channels), one chunk each |
| `frames/exposure_begin_us`, `frames/exposure_end_us` | `[f]` int64 | exposure, us, relative to `t_offset` |
| `frames/timestamp_us` | `[f]` int64 (optional: mid-exposure) | the camera's frame time, us, relative to `t_offset` |
| root attrs `width`, `height` | int | sensor size, px (else the frames' size) |

Frames may be stored in any order; a `Recording` presents them sorted by exposure begin
(stable), as `Frames` does. Times come back as float64 s on the file's own clock.
"""

import contextlib
import inspect
import math
import operator
import pathlib
import sys
from collections import deque
from collections.abc import Iterator
from typing import NamedTuple

import equinox as eqx
import numpy as np
from jaxtyping import Float

from . import _prophesee
from ._errors import InputError, NotAvailableError
from ._events import Events
from ._files import (
    PathLike,
    aedat_image,
    atomic_write,
    check_readable,
    choose_time_unit,
    format_of,
    h5_check_storage,
    h5_layout,
    h5_slice,
    h5_t_offset,
    to_seconds,
    wrap_errors,
)


_RECORDING_FORMATS = {".aedat4": "aedat4", ".h5": "hdf5", ".hdf5": "hdf5"}
_IMAGE_DTYPES = (np.uint8, np.uint16, np.float32)


class Frame(NamedTuple):
    """One APS frame with its exposure, as `Frames[k]` and iteration over `Frames` yield it.

    Attributes:
        image: `[h, w]` (grey) or `[h, w, 3]` (RGB) float32 in [0, 1] (a view into `Frames.images`).
        t_begin: exposure begin, s (float64, the file's clock).
        t_end: exposure end, s.
        timestamp: the frame's own timestamp as the camera reports it, s.
    """

    image: Float[np.ndarray, "h w *c"]
    t_begin: float
    t_end: float
    timestamp: float


class Frames(eqx.Module):
    """APS frames of a recording, in time order; a sequence of `Frame`s.

    Attributes:
        images: `[n, height, width]` (grey) or `[n, height, width, 3]` (RGB) float32 in `[0, 1]`.
        exposure_begin: `[n]` float64, start of each frame's exposure, s.
        exposure_end: `[n]` float64, end of each frame's exposure, s.
        timestamps: `[n]` float64, the frame's own timestamp as the camera reports it, s.
        sensor_size: `(width, height)` in px.

    `len(frames)`, `frames[k]` (a `Frame`; negative `k` counts from the end) and `for frame in
    frames` give one frame with its exposure; `frames[a:b:c]` is a `Frames` of those frames
    (views of the arrays, the same sensor size).
    """

    images: Float[np.ndarray, "n h w *c"]
    exposure_begin: Float[np.ndarray, " n"]
    exposure_end: Float[np.ndarray, " n"]
    timestamps: Float[np.ndarray, " n"]
    sensor_size: tuple[int, int] = eqx.field(static=True)

    def __len__(self) -> int:
        return int(self.images.shape[0])

    def __getitem__(self, index):
        if isinstance(index, slice):
            return Frames(
                images=self.images[index], exposure_begin=self.exposure_begin[index],
                exposure_end=self.exposure_end[index], timestamps=self.timestamps[index],
                sensor_size=self.sensor_size,
            )
        try:
            k = operator.index(index)
        except TypeError:
            raise TypeError(f"Frames indices must be integers or slices, not {type(index).__name__}") from None
        n = len(self)
        if not -n <= k < n:
            raise IndexError(f"frame index {k} out of range for {n} frames")
        k %= n
        return Frame(
            self.images[k], float(self.exposure_begin[k]), float(self.exposure_end[k]), float(self.timestamps[k])
        )

    def __iter__(self) -> Iterator[Frame]:
        for k in range(len(self)):
            yield self[k]


class RecordingFrame(NamedTuple):
    """One frame of a recording with the events around its exposure.

    Attributes:
        index: position in time order (by exposure begin), `0..n_frames-1`; the row of
            `Recording.exposures` and `Recording.timestamps`.
        image: `[h, w]` (grey) or `[h, w, 3]` (RGB) float32 in [0, 1].
        t_begin: exposure begin, s (float64, the file's clock).
        t_end: exposure end, s.
        events: every event with `t_begin - margin <= t < t_end + margin` (possibly none:
            a zero-length `Events` with the recording's sensor size).
        timestamp: the frame's own timestamp as the camera reports it, s.
    """

    index: int
    image: Float[np.ndarray, "h w *c"]
    t_begin: float
    t_end: float
    events: Events
    timestamp: float


class Recording:
    """An open recording: frame metadata in memory, pixels and events read on demand.

    Use `open_recording(path)`; a context manager (`with open_recording(p) as rec: ...`).

    Attributes:
        path: the file.
        format: "aedat4", "hdf5", or "raw" / "dat" (a `TriggerRecording`).
        sensor_size: `(width, height)` px of the event sensor.
        n_frames: number of frames (also `len(rec)`).
        frame_shape: `(h, w)` or `(h, w, 3)`, the shape of every image.
        channels: 1 (grey) or 3 (RGB).
        exposures: `[n_frames, 2]` float64 s, (begin, end) per frame, sorted by begin.
        timestamps: `[n_frames]` float64 s, the frames' own timestamps, in the same order.
        n_events: number of events in the file.
        event_time_range: `(first, last)` event time, s.
        peak_buffered_events: AEDAT4 only, the most events the last `iter_frames` held in
            its rolling buffer at once (a diagnostic for the memory bound; 0 for HDF5).
    """

    path: pathlib.Path
    format: str
    sensor_size: tuple[int, int]
    frame_shape: tuple[int, ...]
    exposures: Float[np.ndarray, "n 2"]
    timestamps: Float[np.ndarray, " n"]
    n_events: int
    event_time_range: tuple[float, float]
    peak_buffered_events: int

    def __init__(self):
        raise TypeError("use jaxdeblur.open_recording(path) to open a recording")

    # -- common surface ---------------------------------------------------------------------

    @property
    def n_frames(self) -> int:
        return int(self.exposures.shape[0])

    def __len__(self) -> int:
        return self.n_frames

    @property
    def channels(self) -> int:
        return 1 if len(self.frame_shape) == 2 else 3

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Release the file (HDF5); further reads raise. Closing twice is harmless."""
        self._closed = True

    def __repr__(self) -> str:
        state = " (closed)" if self._closed else ""
        return (
            f"Recording({str(self.path)!r}, {self.format}, {self.n_frames} frames "
            f"{'x'.join(map(str, self.frame_shape))}, {self.n_events} events, "
            f"sensor {self.sensor_size[0]}x{self.sensor_size[1]}){state}"
        )

    def _check_open(self) -> None:
        if self._closed:
            raise InputError(f"{self.path}: the recording has been closed")

    def iter_frames(self, start: int = 0, stop: int | None = None, *, margin: float = 0.0) -> Iterator[RecordingFrame]:
        """Yield frames `start..stop-1` (time order, Python slice rules) with their events.

        Args:
            start, stop: frame positions in time order (negative counts from the end).
            margin: s, widen each frame's event slice to `[t_begin - margin, t_end + margin)`
                (the estimator's windows reach past the exposure; >= 0).

        Memory: HDF5 reads one image and one slice per frame. AEDAT4 makes one forward pass
        holding only the event packets that overlap a frame still to come (at most the events
        from the next frame's `t_begin - margin` to the furthest point decoded), and the
        decoded images of frames that came in the file before their turn.
        """
        self._check_open()
        margin = float(margin)
        if not (math.isfinite(margin) and margin >= 0.0):
            raise InputError(f"{self.path}: margin must be finite and >= 0 s, got {margin}")
        start, stop, _ = slice(start, stop).indices(self.n_frames)
        return self._iter(start, stop, margin)

    def events_between(self, t0: float, t1: float) -> Events:
        """Events with `t0 <= t < t1` (s); possibly none (a zero-length `Events`).

        HDF5: a binary search. AEDAT4: a forward scan from the start of the file, stopping at
        the first event packet past `t1` (cost grows with `t1`'s place in the file).
        """
        self._check_open()
        t0, t1 = float(t0), float(t1)
        if not (t1 >= t0) or math.isnan(t0):
            raise InputError(f"{self.path}: events_between needs t0 <= t1, got ({t0}, {t1})")
        return self._between(t0, t1)

    def read_all(self):
        """`(Events, Frames)`: the whole recording in memory (what `read_recording` returns)."""
        self._check_open()
        events = self._between(-math.inf, math.inf)
        images = np.empty((self.n_frames, *self.frame_shape), np.float32)  # filled in place: no stacked copy
        for fr in self._iter(0, self.n_frames, 0.0, with_events=False):
            images[fr.index] = fr.image
        return events, Frames(
            images=images, exposure_begin=self.exposures[:, 0].copy(), exposure_end=self.exposures[:, 1].copy(),
            timestamps=self.timestamps.copy(), sensor_size=self.sensor_size,
        )

    def _events(self, x, y, t, p) -> Events:
        if p.dtype.kind == "u" and (p.size == 0 or p.max() <= 1):
            p = p.astype(np.bool_)  # 0/1 as booleans: the same polarity, without np.unique's cost
        return Events(x, y, t, p, self.sensor_size, source=str(self.path))

    def _set_frames(self, stamps_us: np.ndarray, offset_us: float = 0.0) -> np.ndarray:
        """Sort `[n, 3]` (timestamp, begin, end) us frame times by begin; returns the order."""
        stamps = (np.asarray(stamps_us, np.float64) + offset_us) / 1e6
        order = np.argsort(stamps[:, 1], kind="stable")
        self.exposures = np.ascontiguousarray(stamps[order, 1:3])
        self.timestamps = np.ascontiguousarray(stamps[order, 0])
        return order


# ------------------------------------------------------------------------------------------
# AEDAT4


def _aedat_streams(decoder):
    streams = decoder.id_to_stream()
    ev_ids = sorted(i for i, s in streams.items() if s["type"] == "events")
    fr_ids = sorted(i for i, s in streams.items() if s["type"] == "frame")

    def size(sids):
        s = streams.get(sids[0], {}) if sids else {}
        return (int(s["width"]), int(s["height"])) if "width" in s and "height" in s else None

    return (ev_ids[0] if ev_ids else None), (fr_ids[0] if fr_ids else None), size(ev_ids), size(fr_ids)


class Aedat4Recording(Recording):
    """A `Recording` of an `.aedat4` file: one forward pass of the `aedat` decoder to open
    (frame headers only), one more per `iter_frames` (see the module docstring)."""

    def __init__(self, path: pathlib.Path, sensor_size):
        import aedat

        self.path, self.format, self._closed = path, "aedat4", False
        self.peak_buffered_events = 0
        # The one pass of opening: only frame headers are kept; aedat decodes each packet
        # whole (it has no way to skip), so the pixels and events are dropped at once.
        decoder = aedat.Decoder(str(path))
        self._ev_id, self._fr_id, ev_size, _ = _aedat_streams(decoder)
        stamps, n_events, t_first, t_last, x_max, y_max = [], 0, None, None, -1, -1
        raw_shape = None
        for packet in decoder:
            sid = packet["stream_id"]
            if sid == self._ev_id and "events" in packet:
                ev = packet["events"]
                if len(ev):
                    n_events += len(ev)
                    t_first = int(ev["t"][0]) if t_first is None else t_first
                    t_last = int(ev["t"][-1])
                    if ev_size is None and sensor_size is None:
                        x_max, y_max = max(x_max, int(ev["x"].max())), max(y_max, int(ev["y"].max()))
            elif sid == self._fr_id and "frame" in packet:
                fr = packet["frame"]
                pix = fr["pixels"]
                if raw_shape is None:
                    self.frame_shape = aedat_image(path, 0, pix, None).shape
                    raw_shape = pix.shape
                elif pix.shape != raw_shape:  # the same message as read_frames
                    aedat_image(path, len(stamps), pix, self.frame_shape)
                stamps.append((fr["t"], fr["exposure_begin_t"], fr["exposure_end_t"]))
        if not stamps:
            raise InputError(f"{path}: the recording contains no APS frames")
        if n_events == 0:
            raise InputError(f"{path}: contains no events")
        self._order = self._set_frames(np.array(stamps, np.float64))
        # rank[k]: time-order position of the k-th frame packet in the file
        self._rank = np.empty(len(stamps), np.int64)
        self._rank[self._order] = np.arange(len(stamps))
        self.n_events = n_events
        self.event_time_range = (t_first / 1e6, t_last / 1e6)
        self.sensor_size = tuple(sensor_size or ev_size or (x_max + 1, y_max + 1))

    def _packets(self):
        """Event packets `(t s, x, y, on)` and frame pixels `("frame", k, pixels)` in file order."""
        import aedat

        k = 0
        for packet in aedat.Decoder(str(self.path)):
            sid = packet["stream_id"]
            if sid == self._ev_id and "events" in packet:
                ev = packet["events"]
                if len(ev):
                    # uint64 us -> float64, then a division, as read_recording does (bit-equal)
                    yield "events", (ev["t"].astype(np.float64) / 1e6, ev["x"], ev["y"], ev["on"])
            elif sid == self._fr_id and "frame" in packet:
                yield "frame", (k, packet["frame"]["pixels"])
                k += 1

    def _iter(self, start, stop, margin, with_events=True):
        with wrap_errors(self.path, "aedat4"):
            yield from self._iter_inner(start, stop, margin, with_events)

    def _iter_inner(self, start, stop, margin, with_events):
        if start >= stop:
            return
        lo = self.exposures[:, 0] - margin  # sorted: begin is
        hi = self.exposures[:, 1] + margin
        # reach[j]: furthest window end among frames 0..j; an event before reach[j] with
        # t >= lo[i] for some yielded i <= j may belong to frame i (the disorder check)
        reach = np.maximum.accumulate(hi)
        buffer: deque = deque()  # event packets (t, x, y, on) that may overlap frames >= nxt
        buffered = 0
        pending: dict[int, np.ndarray] = {}  # decoded images waiting for their turn
        nxt = start
        frontier = -math.inf  # furthest event time decoded (every earlier one seen, if sorted)
        self.peak_buffered_events = 0

        def ready(i: int) -> bool:
            return i in pending and (frontier >= hi[i] or not with_events)

        def emit(i: int) -> RecordingFrame:
            ev = self._slice(buffer, lo[i], hi[i]) if with_events else None
            image = pending.pop(i)
            t0, t1 = self.exposures[i]
            return RecordingFrame(i, image, float(t0), float(t1), ev, float(self.timestamps[i]))

        for kind, item in self._packets():
            if kind == "frame":
                k, pixels = item
                i = int(self._rank[k])
                if start <= i < stop:
                    pending[i] = aedat_image(self.path, k, pixels, self.frame_shape)
            elif with_events:
                t, x, y, on = item
                t_min, t_max = t.min(), t.max()
                if nxt > start and t_min < reach[nxt - 1]:
                    self._check_not_missed(t, lo[start:nxt], hi[start:nxt])
                frontier = max(frontier, t_max)
                if t_max >= lo[nxt]:
                    buffer.append(item)
                    buffered += len(t)
                    self.peak_buffered_events = max(self.peak_buffered_events, buffered)
            while nxt < stop and ready(nxt):
                yield emit(nxt)
                nxt += 1
                if nxt < stop:  # drop the packets wholly before every frame still to come
                    while buffer and buffer[0][0].max() < lo[nxt]:
                        buffered -= len(buffer.popleft()[0])
            if nxt >= stop:
                return
        frontier = math.inf  # the end of the file: every event has been seen
        while nxt < stop:
            if nxt not in pending:
                raise InputError(f"{self.path}: frame {nxt} vanished from the file (was it changed since it was opened?)")
            yield emit(nxt)
            nxt += 1

    def _check_not_missed(self, t, lo, hi) -> None:
        """Refuse events that land in a frame already yielded (packets out of time order)."""
        near = hi > t.min()  # the frames such an event could belong to (usually the last few)
        lo, hi = lo[near], hi[near]
        if np.any((t[:, None] >= lo[None, :]) & (t[:, None] < hi[None, :])):
            raise InputError(
                f"{self.path}: event packets are out of time order by more than the frames' "
                f"spacing (an event at {t.min():.6f} s came after later ones); streaming cannot "
                f"slice it: use read_recording, which sorts the whole file"
            )

    def _slice(self, buffer, t0: float, t1: float) -> Events:
        if not buffer:
            return self._events(*(np.empty(0, np.int32),) * 2, np.empty(0), np.empty(0, np.int8))
        t, x, y, on = (np.concatenate([b[k] for b in buffer]) for k in range(4))
        if t.shape[0] < 2 or np.all(t[1:] >= t[:-1]):
            i0, i1 = np.searchsorted(t, [t0, t1], side="left")
            return self._events(x[i0:i1], y[i0:i1], t[i0:i1], on[i0:i1])
        keep = (t >= t0) & (t < t1)  # unsorted within the buffer: Events sorts (and warns)
        return self._events(x[keep], y[keep], t[keep], on[keep])

    def _between(self, t0, t1):
        parts = deque()
        with wrap_errors(self.path, "aedat4"):
            for kind, item in self._packets():
                if kind != "events":
                    continue
                t = item[0]
                if t[0] >= t1:
                    break
                if t.max() >= t0:
                    parts.append(item)
        return self._slice(parts, t0, t1)


# ------------------------------------------------------------------------------------------
# HDF5


class Hdf5Recording(Recording):
    """A `Recording` of an HDF5 recording (the layout in the module docstring): event slices
    by binary search on `events/t`, images read one at a time."""

    def __init__(self, path: pathlib.Path, sensor_size):
        import h5py

        self.path, self.format, self._closed = path, "hdf5", False
        self.peak_buffered_events = 0
        self._file = h5py.File(path, "r")
        try:
            self._open(h5py, sensor_size)
        except BaseException:
            self._file.close()
            raise

    def _open(self, h5py, sensor_size):
        f, path = self._file, self.path
        frames = f.get("frames")
        if not isinstance(frames, h5py.Group) or "images" not in frames:
            found = ", ".join(sorted(f.keys())) or "nothing"
            raise InputError(
                f"{path}: not a recording: no frames/images dataset (found {found}); "
                f"an event file is read with read_events"
            )
        self._lay = lay = h5_layout(f, path)
        self._unit = choose_time_unit(None, lay.stored_unit, path)
        self._images = images = frames["images"]
        if not isinstance(images, h5py.Dataset):
            raise InputError(f"{path}: frames/images is a group, expected a dataset of images")
        h5_check_storage(path, images)
        if not (images.ndim == 3 or (images.ndim == 4 and images.shape[3] == 3)) or images.shape[0] == 0:
            raise InputError(f"{path}: frames/images must be [n, h, w] or [n, h, w, 3] with n >= 1, got {images.shape}")
        if images.dtype not in _IMAGE_DTYPES and images.dtype != np.float64:
            raise InputError(f"{path}: frames/images has dtype {images.dtype}; expected uint8, uint16 or float")
        n = images.shape[0]
        cols = []
        for name in ("timestamp_us", "exposure_begin_us", "exposure_end_us"):
            if name not in frames:
                if name == "timestamp_us":
                    cols.append(None)
                    continue
                raise InputError(f"{path}: recording lacks frames/{name}")
            ds = frames[name]
            if not isinstance(ds, h5py.Dataset) or ds.shape != (n,) or ds.dtype.kind not in "iuf":
                raise InputError(f"{path}: frames/{name} must be [{n}] numeric (one per image), got {getattr(ds, 'shape', 'a group')} {getattr(ds, 'dtype', '')}")
            col = ds[()].astype(np.float64)
            if not np.all(np.isfinite(col)):
                raise InputError(f"{path}: frames/{name} contains NaN or inf")
            cols.append(col)
        if cols[0] is None:
            cols[0] = 0.5 * (cols[1] + cols[2])
        bad = np.flatnonzero(cols[2] <= cols[1])
        if bad.size:
            k = int(bad[0])
            raise InputError(f"{path}: frame {k} has exposure end <= begin ({cols[2][k]:.0f} <= {cols[1][k]:.0f} us)")
        offset_us = h5_t_offset(f, path)
        self._order = self._set_frames(np.stack(cols, axis=1), offset_us)
        self.frame_shape = tuple(int(s) for s in images.shape[1:])
        self.n_events = int(lay.t.shape[0])
        if self.n_events == 0:
            raise InputError(f"{path}: contains no events")
        ends = to_seconds(np.array([lay.t[0], lay.t[-1]], np.float64), self._unit, lay.offset)
        self.event_time_range = (float(ends[0]), float(ends[1]))
        h, w = self.frame_shape[:2]
        self.sensor_size = tuple(sensor_size or lay.sensor_size or (w, h))

    def close(self) -> None:
        if not self._closed:
            self._file.close()
        self._closed = True

    def _image(self, i: int) -> np.ndarray:
        k = int(self._order[i])
        pix = self._images[k]
        if pix.dtype.kind == "u":
            return pix.astype(np.float32) / np.float32(np.iinfo(pix.dtype).max)
        pix = pix.astype(np.float32)
        if not np.all(np.isfinite(pix)) or pix.min() < 0.0 or pix.max() > 1.0:
            raise InputError(f"{self.path}: frames/images[{k}] is float but not finite in [0, 1]")
        return pix

    def _iter(self, start, stop, margin, with_events=True):
        with wrap_errors(self.path, "hdf5"):
            hint = 0  # begins are sorted and the margin fixed: slices only move forward
            for i in range(start, stop):
                self._check_open()
                t0, t1 = (float(v) for v in self.exposures[i])
                events = None
                if with_events:
                    events, hint = self._read(t0 - margin, t1 + margin, hint)
                yield RecordingFrame(i, self._image(i), t0, t1, events, float(self.timestamps[i]))

    def _read(self, t0, t1, hint=0) -> tuple[Events, int]:
        """Events in `[t0, t1)` s and the dataset index of the first (a lower bound for later slices)."""
        if math.isinf(t0) and math.isinf(t1):
            raw, first = h5_slice(self.path, self._lay, self._unit, None)
            return self._events(raw.x, raw.y, raw.t, raw.p), first
        # infinite bounds are clamped to the events' own range (the search needs numbers)
        t0 = max(t0, self.event_time_range[0])
        t1 = min(t1, math.nextafter(self.event_time_range[1], math.inf))
        if t1 <= t0:
            empty = np.empty(0, np.int32)
            return self._events(empty, empty, np.empty(0), np.empty(0, np.int8)), hint
        raw, first = h5_slice(self.path, self._lay, self._unit, (t0, t1), hint)
        return self._events(raw.x, raw.y, raw.t, raw.p), first

    def _between(self, t0, t1):
        with wrap_errors(self.path, "hdf5"):
            return self._read(t0, t1)[0]


# ------------------------------------------------------------------------------------------
# Prophesee events + frame files, exposures from external trigger edges


class TriggerRecording(Recording):
    """A `Recording` made of a Prophesee event file (`.raw`; `.dat` has no triggers) and a
    folder of frame images from a separate camera whose exposures drive a trigger input.

    The frame files (sorted by name) are paired in order with the exposures on trigger
    channel `channel`: a rising edge (value 1) begins an exposure and the next falling edge
    (value 0) ends it; `invert=True` reads falling as begin and rising as end. Opening scans
    the event file once (trigger edges, event count, time range, resume checkpoints); each
    frame's events are then decoded from the last checkpoint before its slice, one chunk or
    two, so memory holds a frame's events and one chunk.

    Use `jaxdeblur.io.open_trigger_recording`, which supplies the image reader.
    """

    def __init__(self, path: pathlib.Path, frames_dir, channel: int, *, invert: bool, sensor_size,
                 read_image, image_suffixes):
        self.path, self._closed, self.peak_buffered_events = path, False, 0
        self.format = format_of(path, None, _prophesee.FORMATS, "event file for a trigger recording")
        with wrap_errors(path, self.format):
            self._pf = pf = _prophesee.open_file(path, self.format)
            n, t_first, t_last, x_max, y_max, trig = 0, None, None, -1, -1, []
            for dec in pf.iter_chunks():
                if dec.t.size:
                    n += dec.t.size
                    t_first = int(dec.t[0]) if t_first is None else t_first
                    t_last = int(dec.t[-1])
                    x_max, y_max = max(x_max, int(dec.x.max())), max(y_max, int(dec.y.max()))
                if dec.trig_t.size:
                    trig.append((dec.trig_t, dec.trig_channel, dec.trig_value))
        if n == 0:
            raise InputError(f"{path}: contains no events")
        self.n_events = n
        self.event_time_range = (t_first / 1e6, t_last / 1e6)
        begin_us, end_us = self._pair(trig, int(channel), bool(invert))
        self._frame_paths = self._frame_files(pathlib.Path(frames_dir), image_suffixes, begin_us.size, channel)
        self._read_image = read_image
        self.frame_shape = tuple(self._load(0).shape)
        self._set_frames(np.stack([0.5 * (begin_us + end_us), begin_us, end_us], axis=1))
        h, w = self.frame_shape[:2]
        self.sensor_size = tuple(sensor_size or pf.header.sensor_size or (w, h))

    def _pair(self, trig, channel: int, invert: bool):
        """Exposure `(begin, end)` us of the edges on `channel`, which must alternate
        begin, end, begin, ... (an `InputError` naming the file otherwise)."""
        t, ch, v = ((np.concatenate([c[k] for c in trig]) for k in range(3)) if trig
                    else (np.empty(0, np.int64), np.empty(0, np.int16), np.empty(0, np.uint8)))
        on = ch == channel
        if not on.any():
            found = ", ".join(str(c) for c in np.unique(ch)) or "none"
            raise InputError(f"{self.path}: no trigger edges on channel {channel} (channels with edges: {found})")
        order = np.argsort(t[on], kind="stable")
        t, v = t[on][order], v[on][order]
        is_begin = v == (0 if invert else 1)
        names = ("falling", "rising") if not invert else ("rising", "falling")
        expected = np.arange(t.size) % 2 == 0
        bad = np.flatnonzero(is_begin != expected)
        if bad.size or t.size % 2:
            k = int(bad[0]) if bad.size else t.size - 1
            what = f"a {names[int(v[k])]} edge where an exposure {'begin' if expected[k] else 'end'} was expected"
            if not bad.size:
                what = "an exposure begin with no end"
            raise InputError(
                f"{self.path}: unpaired trigger edge on channel {channel} at {t[k] / 1e6:.6f} s: {what} "
                f"(rising = begin, falling = end{', inverted' if invert else ''})"
            )
        if (zero := np.flatnonzero(t[1::2] <= t[0::2])).size:  # edges sorted: only equal times
            raise InputError(f"{self.path}: exposure {int(zero[0])} on trigger channel {channel} has end <= begin "
                             f"(both edges at {t[2 * int(zero[0])] / 1e6:.6f} s)")
        return t[0::2].astype(np.float64), t[1::2].astype(np.float64)

    def _frame_files(self, folder: pathlib.Path, suffixes, n_pairs: int, channel) -> list[pathlib.Path]:
        if not folder.is_dir():
            raise InputError(f"{folder}: no such folder of frames")
        files = sorted(p for p in folder.iterdir()
                       if p.is_file() and p.suffix.lower() in suffixes and not p.name.startswith("."))
        if len(files) != n_pairs:
            raise InputError(
                f"{self.path}: {n_pairs} exposures on trigger channel {channel} but {len(files)} frame "
                f"files in {folder}; they must match one to one"
            )
        return files

    def _load(self, k: int) -> np.ndarray:
        image = self._read_image(self._frame_paths[k])[0]
        if hasattr(self, "frame_shape") and image.shape != self.frame_shape:
            raise InputError(f"{self._frame_paths[k]}: frame is {image.shape}, the first frame is {self.frame_shape}")
        return image

    def _iter(self, start, stop, margin, with_events=True):
        for i in range(start, stop):
            self._check_open()
            t0, t1 = (float(v) for v in self.exposures[i])
            events = self._between(t0 - margin, t1 + margin) if with_events else None
            yield RecordingFrame(i, self._load(i), t0, t1, events, float(self.timestamps[i]))

    def _between(self, t0, t1):
        window = None if (math.isinf(t0) and math.isinf(t1)) else (t0 * 1e6 - 1, t1 * 1e6 + 1)
        with wrap_errors(self.path, self.format):
            dec = self._pf.read(window)
        t = to_seconds(dec.t, "us")
        i0, i1 = (0, t.size) if window is None else np.searchsorted(t, [t0, t1], side="left")
        return self._events(dec.x[i0:i1], dec.y[i0:i1], t[i0:i1], dec.p[i0:i1])


# ------------------------------------------------------------------------------------------
# Public API


def open_recording(path: PathLike, *, sensor_size: tuple[int, int] | None = None) -> Recording:
    """Open a recording (`.aedat4`, or `.h5`/`.hdf5` in the layout of the module docstring).

    Args:
        path: the file.
        sensor_size: `(width, height)` px; overrides the file's (the AEDAT4 event stream's
            size, the HDF5 `width`/`height` attributes, else the frames' size for HDF5 or
            max + 1 of the events for AEDAT4).

    Returns:
        A `Recording` (close it, or use it as a context manager). AEDAT4 opening decodes the
        file once (keeping frame headers only); HDF5 opening reads only the frame times.

    Raises:
        InputError: missing, unreadable, truncated or unknown file; no frames (not a
            recording); no events; inconsistent frame datasets.
    """
    path = check_readable(path)
    fmt = format_of(path, None, _RECORDING_FORMATS, "recording")
    with wrap_errors(path, fmt):
        if fmt == "aedat4":
            return Aedat4Recording(path, sensor_size)
        return Hdf5Recording(path, sensor_size)


# ------------------------------------------------------------------------------------------
# Writing the HDF5 layout (and the choice of writer by suffix)


_CHUNK_EVENTS = 1 << 16  # events per HDF5 chunk: a bisection step decompresses at most this


class RecordingWriter:
    """Write an HDF5 recording in pieces (bounded memory), atomically; for a `.aedat4` path
    it is an `Aedat4RecordingWriter` (same methods, AEDAT4's rules).

    Usage:

        with RecordingWriter("rec.h5", (346, 260)) as w:
            w.add_events(events_part)            # in time order, any number of calls
            w.add_frame(image, t_begin, t_end)   # any order, any time
        # the file appears at "rec.h5" only when the block exits without an exception

    Args:
        path: the `.h5` / `.hdf5` file to write (replaced if it exists), or `.aedat4`.
        sensor_size: `(width, height)` px; every `add_events` packet must have it.
        t_offset: us subtracted from every stored time (an int); default the first event's
            time (rounded to us), so `events/t` starts at 0 as in DSEC. Must not exceed it.
        compression: h5py compression for the datasets (e.g. "gzip", "lzf"), default none.

    Times are stored as whole microseconds (rounded), like `write_events`: times on a 1 us
    grid read back exactly. Frame times are kept in memory (24 bytes a frame) and written on
    close, when `t_offset` is known; images and events go to the file as they come.
    """

    def __new__(cls, path: PathLike, *args, **kwargs):
        if cls is RecordingWriter and format_of(pathlib.Path(path), None, _RECORDING_FORMATS, "recording output") == "aedat4":
            cls = Aedat4RecordingWriter
        return super().__new__(cls)

    def __init__(self, path: PathLike, sensor_size: tuple[int, int], *, t_offset: int | None = None,
                 compression: str | None = None):
        self.path = pathlib.Path(path)
        format_of(self.path, None, {".h5": "hdf5", ".hdf5": "hdf5"}, "recording output")
        w, h = (int(s) for s in sensor_size)
        if not (0 < w <= 65536 and 0 < h <= 65536):
            raise InputError(f"{self.path}: sensor size must be positive and fit uint16, got {sensor_size}")
        self.sensor_size = (w, h)
        self._t_offset = None if t_offset is None else int(t_offset)
        self._compression = compression
        self._stack: contextlib.ExitStack | None = None
        self.n_events = 0
        self.n_frames = 0

    def __enter__(self) -> "RecordingWriter":
        stack = contextlib.ExitStack()
        try:
            self._open(stack, stack.enter_context(atomic_write(self.path)))
        except BaseException:
            stack.close()
            raise
        self._stack = stack
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        stack, self._stack = self._stack, None
        if stack is None:
            return False
        try:
            if exc_type is None:
                self._check_complete()
                self._finish()
        except BaseException:
            self._release()
            stack.__exit__(*sys.exc_info())
            raise
        self._release()
        return stack.__exit__(exc_type, exc, tb)

    def _open(self, stack: contextlib.ExitStack, tmp: pathlib.Path) -> None:
        """Open the temporary file `tmp` (closed by `stack`) and reset the writing state."""
        import h5py

        self._file = stack.enter_context(h5py.File(tmp, "w"))
        g = self._file.create_group("events")
        self._ds = {}
        for name, dtype in (("x", np.uint16), ("y", np.uint16), ("t", np.int64), ("p", np.uint8)):
            self._ds[name] = g.create_dataset(
                name, shape=(0,), maxshape=(None,), dtype=dtype, chunks=(_CHUNK_EVENTS,),
                compression=self._compression,
            )
        self._ds["t"].attrs["time_unit"] = "us"
        self._last_us = None
        self._ms_to_idx: list[np.ndarray] = []
        self._next_ms = 0
        self._frame_times: list[tuple[float, float, float]] = []
        self._images = None

    def _release(self) -> None:
        """Drop what `stack` does not close, before the temporary file is renamed or removed."""

    def _check_writing(self) -> None:
        if self._stack is None:
            raise InputError(f"{self.path}: RecordingWriter is not open (use it in a `with` block)")

    def _check_packet(self, events: Events) -> None:
        """Refuse a packet that is not `Events` of this recording's sensor, or a closed writer."""
        self._check_writing()
        if not isinstance(events, Events):
            raise InputError(f"{self.path}: add_events needs an Events packet, got {type(events).__name__}")
        if events.sensor_size != self.sensor_size:
            raise InputError(f"{self.path}: events are for a {events.sensor_size} sensor, the recording is {self.sensor_size}")

    def add_events(self, events: Events) -> None:
        """Append a packet of events; packets must come in time order (each sorted, as `Events` is)."""
        self._check_packet(events)
        n = len(events)
        if n == 0:
            return
        t_us = np.round(events.t * 1e6).astype(np.int64)
        if self._t_offset is None:
            self._t_offset = int(t_us[0])
        t_us -= self._t_offset
        if t_us[0] < (0 if self._last_us is None else self._last_us):
            what = "t_offset" if self._last_us is None else "the last event already written"
            raise InputError(
                f"{self.path}: events must be added in time order, at or after {what} "
                f"(this packet starts {t_us[0]} us after t_offset)"
            )
        i0 = self.n_events
        for name, data in (("x", events.x), ("y", events.y), ("t", t_us), ("p", events.p > 0)):
            ds = self._ds[name]
            ds.resize((i0 + n,))
            ds[i0:] = data
        # DSEC's ms_to_idx[k] = first event with t >= k ms: the entries this packet settles are
        # those with k ms <= its last event (a later packet cannot have an earlier event).
        ks = np.arange(self._next_ms, t_us[-1] // 1000 + 1, dtype=np.int64)
        self._ms_to_idx.append(i0 + np.searchsorted(t_us, ks * 1000, side="left"))
        self._next_ms = int(t_us[-1] // 1000 + 1)
        self._last_us = int(t_us[-1])
        self.n_events += n

    def add_frame(self, image, t_begin: float, t_end: float, *, timestamp: float | None = None) -> None:
        """Append a frame: `image` `[h, w]` or `[h, w, 3]` (uint8, uint16, or float in [0, 1]);
        exposure `[t_begin, t_end]` s; `timestamp` s (default mid-exposure). All frames share
        the first one's shape and dtype (float is stored as float32)."""
        self._check_writing()
        img = np.asarray(image)
        if img.ndim == 3 and img.shape[2] == 1:
            img = img[..., 0]
        if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)) or img.size == 0:
            raise InputError(f"{self.path}: frame {self.n_frames} must be [h, w] or [h, w, 3], got shape {img.shape}")
        if img.dtype.kind == "f":
            img = img.astype(np.float32)
            if not np.all(np.isfinite(img)) or img.min() < 0.0 or img.max() > 1.0:
                raise InputError(f"{self.path}: frame {self.n_frames} is float but not finite in [0, 1]")
        elif img.dtype not in (np.uint8, np.uint16):
            raise InputError(f"{self.path}: frame {self.n_frames} has dtype {img.dtype}; expected uint8, uint16 or float")
        t0, t1 = float(t_begin), float(t_end)
        ts = 0.5 * (t0 + t1) if timestamp is None else float(timestamp)
        if not (math.isfinite(t0) and math.isfinite(t1) and math.isfinite(ts) and t1 > t0):
            raise InputError(f"{self.path}: frame {self.n_frames} needs finite times with t_end > t_begin, got [{t0}, {t1}] s")
        if self._images is None:
            self._images = self._file.create_group("frames").create_dataset(
                "images", shape=(0, *img.shape), maxshape=(None, *img.shape), dtype=img.dtype,
                chunks=(1, *img.shape), compression=self._compression,
            )
        elif img.shape != self._images.shape[1:] or img.dtype != self._images.dtype:
            raise InputError(
                f"{self.path}: frame {self.n_frames} is {img.shape} {img.dtype}, frame 0 is "
                f"{self._images.shape[1:]} {self._images.dtype}"
            )
        self._images.resize((self.n_frames + 1, *img.shape))
        self._images[self.n_frames] = img
        self._frame_times.append((ts, t0, t1))
        self.n_frames += 1

    def _check_complete(self) -> None:
        """Refuse to close a recording without events or without frames."""
        if self.n_events == 0:
            raise InputError(f"{self.path}: no events were added (a recording needs events)")
        if self.n_frames == 0:
            raise InputError(f"{self.path}: no frames were added (a recording needs frames)")

    def _finish(self) -> None:
        """Write what is known only at the end: the ms index, `t_offset` and the frame times."""
        f = self._file
        ms = np.concatenate([*self._ms_to_idx, [self.n_events]])  # one past the last, as write_events
        f.create_dataset("ms_to_idx", data=ms.astype(np.uint64))
        f.create_dataset("t_offset", data=np.int64(self._t_offset))
        times_us = np.round(np.asarray(self._frame_times, np.float64) * 1e6).astype(np.int64) - self._t_offset
        frames = f["frames"]
        for k, name in enumerate(("timestamp_us", "exposure_begin_us", "exposure_end_us")):
            frames.create_dataset(name, data=times_us[:, k])
        f.attrs["width"], f.attrs["height"] = self.sensor_size


def write_recording(
    path: PathLike,
    events: Events,
    images,
    exposure_begin,
    exposure_end,
    *,
    timestamps=None,
    compression: str | None = None,
) -> None:
    """Write events and frames as a recording, atomically: an HDF5 recording (module
    docstring layout) for `.h5` / `.hdf5`, AEDAT4 for `.aedat4` (through dv-processing:
    `pip install 'jaxdeblur[aedat4-write]'`; `Aedat4RecordingWriter` says what is stored).

    Args:
        path: `.h5` / `.hdf5` or `.aedat4` output.
        events: all events (`events.sensor_size` becomes the recording's).
        images: `[n, h, w]` or `[n, h, w, 3]` RGB (or a sequence of `[h, w(, 3)]`), uint8,
            uint16 (HDF5 only) or float in [0, 1] (rounded to 8 bits in AEDAT4).
        exposure_begin, exposure_end: `[n]` s, each frame's exposure. AEDAT4 rounds every
            time to the nearest us and needs them >= 0.
        timestamps: `[n]` s, the frames' own times; default mid-exposure (HDF5) or the
            exposure begin (AEDAT4, which can store no other).
        compression: as `RecordingWriter` (HDF5) or `Aedat4RecordingWriter` (AEDAT4).

    Raises:
        InputError: inconsistent arguments, or data the format cannot hold.
        NotAvailableError: `.aedat4` without dv-processing installed.

    For recordings too large for memory, use `RecordingWriter` and add the parts in turn.
    """
    begin = np.atleast_1d(np.asarray(exposure_begin, np.float64))
    end = np.atleast_1d(np.asarray(exposure_end, np.float64))
    n = len(images)
    stamps = 0.5 * (begin + end) if timestamps is None else np.atleast_1d(np.asarray(timestamps, np.float64))
    if not (begin.shape == end.shape == stamps.shape == (n,)):
        raise InputError(
            f"{pathlib.Path(path)}: {n} images need {n} exposure begins, ends and timestamps, got "
            f"{begin.shape}, {end.shape}, {stamps.shape}"
        )
    if format_of(pathlib.Path(path), None, _RECORDING_FORMATS, "recording output") == "aedat4":
        write_aedat4_recording(path, events, images, begin, end, None if timestamps is None else stamps, compression)
        return
    with RecordingWriter(path, events.sensor_size, compression=compression) as w:
        w.add_events(events)
        for k in range(n):
            w.add_frame(images[k], begin[k], end[k], timestamp=stamps[k])


# ------------------------------------------------------------------------------------------
# Writing AEDAT4 (through dv-processing, an optional dependency)


#: What to install for writing `.aedat4` (reading needs only `aedat`, a core dependency).
AEDAT4_WRITE_INSTALL = "pip install 'jaxdeblur[aedat4-write]'"

_AEDAT4_COMPRESSION = {"none": "NONE", "lz4": "LZ4", "lz4_high": "LZ4_HIGH", "zstd": "ZSTD", "zstd_high": "ZSTD_HIGH"}
_AEDAT4_MAX_SIDE = 32767  # dv-processing keeps event coordinates and frame sizes as int16


def _dv_processing():
    """The `dv_processing` module, or a `NotAvailableError` saying what to install."""
    try:
        import dv_processing
    except ImportError:
        raise NotAvailableError(f"writing .aedat4 needs dv-processing: {AEDAT4_WRITE_INSTALL}") from None
    return dv_processing


def _check_size(path: pathlib.Path, size, what: str) -> tuple[int, int]:
    w, h = (int(s) for s in size)
    if not (0 < w <= _AEDAT4_MAX_SIDE and 0 < h <= _AEDAT4_MAX_SIDE):
        raise InputError(f"{path}: {what} must be positive and at most {_AEDAT4_MAX_SIDE} px, got {tuple(size)}")
    return w, h


class Aedat4RecordingWriter(RecordingWriter):
    """Write an AEDAT4 recording (one event stream, one frame stream) through dv-processing,
    in pieces and atomically. `RecordingWriter(path)` returns one when `path` ends in
    `.aedat4`; `open_recording` reads the file back.

    Args:
        path: the `.aedat4` file to write (replaced if it exists).
        sensor_size: `(width, height)` px of the event stream; every `add_events` packet
            must have it.
        frame_size: `(width, height)` px declared for the frame stream (dv-processing refuses
            larger frames); default `sensor_size`.
        compression: "lz4" (default, dv-processing's), "lz4_high", "zstd", "zstd_high" or "none".
        t_offset: must be None: AEDAT4 stores absolute times.

    What is stored, and how it reads back through `open_recording`:

    - Times are int64 microseconds, rounded to the nearest (`round(t * 1e6)`): times on a
      1 us grid read back exactly, others move by at most 0.5 us. AEDAT4 event times are
      unsigned, so every time must be >= 0 s (shift the clock first if it is not).
    - A frame stores its exposure begin as its timestamp and its exposure as a duration, so
      it reads back with `timestamp == t_begin` (a `timestamp` other than `t_begin`, to the
      us, is refused rather than lost).
    - Frames are 8-bit: uint8 grey `[h, w]` or RGB `[h, w, 3]` read back bit-exact (as
      `pixels / 255` float32); float images in [0, 1] are rounded to the nearest of the 256
      levels (exact for values `k / 255`). uint16 is refused (use HDF5 to keep it).
    - Events must come in time order and frames in order of exposure begin (dv-processing
      refuses an earlier timestamp in a stream); `write_recording` sorts the frames and
      writes each after the events up to its exposure end, so a reader's buffer stays small.
    - Polarity is stored as on/off (`p > 0`).

    dv-processing takes events one at a time from Python (about 2 us an event).
    """

    def __init__(self, path: PathLike, sensor_size: tuple[int, int], *, frame_size: tuple[int, int] | None = None,
                 t_offset: int | None = None, compression: str | None = None):
        self.path = pathlib.Path(path)
        format_of(self.path, None, {".aedat4": "aedat4"}, "AEDAT4 output")
        self.sensor_size = _check_size(self.path, sensor_size, "sensor size")
        self.frame_size = _check_size(self.path, frame_size or sensor_size, "frame size")
        if t_offset is not None:
            raise InputError(f"{self.path}: t_offset applies to HDF5 recordings only (AEDAT4 stores absolute times)")
        key = "lz4" if compression is None else str(compression).lower()
        if key not in _AEDAT4_COMPRESSION:
            raise InputError(f"{self.path}: unknown AEDAT4 compression {compression!r}; known: {', '.join(_AEDAT4_COMPRESSION)}")
        self._dv = _dv_processing()
        self._compression = getattr(self._dv.CompressionType, _AEDAT4_COMPRESSION[key])
        self._stack: contextlib.ExitStack | None = None
        self._writer = None
        self.n_events = 0
        self.n_frames = 0

    def _open(self, stack: contextlib.ExitStack, tmp: pathlib.Path) -> None:
        dv = self._dv
        with wrap_errors(self.path, "aedat4", "write"):
            config = dv.io.MonoCameraWriter.Config("jaxdeblur", self._compression)
            config.addEventStream(self.sensor_size)
            config.addFrameStream(self.frame_size)
            self._writer = dv.io.MonoCameraWriter(str(tmp), config)
        self._last_us = 0  # AEDAT4 event times are unsigned
        self._last_frame_us = 0
        self._frame_shape = None

    def _release(self) -> None:
        # Dropping the last reference runs the writer's destructor, which writes the file's
        # index and closes it (it has no close method), before atomic_write renames it.
        self._writer = None

    def _times_us(self, t, what: str) -> np.ndarray:
        """Times s -> int64 us, rounded to the nearest; refuses negative ones."""
        t_us = np.round(np.asarray(t, np.float64) * 1e6).astype(np.int64)
        if t_us.size and t_us.min() < 0:
            raise InputError(
                f"{self.path}: AEDAT4 stores unsigned microseconds, but {what} starts at "
                f"{np.min(t) :.6f} s: shift the times to be >= 0"
            )
        return t_us

    def add_events(self, events: Events) -> None:
        """Append a packet of events; packets must come in time order (each sorted, as `Events` is)."""
        self._check_packet(events)
        if len(events):
            self._write_arrays(events.x, events.y, self._times_us(events.t, "an event packet"), events.p > 0)

    def _write_arrays(self, x, y, t_us, on) -> None:
        """Append sorted events given as checked arrays: `x`, `y` px, `t_us` int64 us, `on` bool."""
        self._check_writing()
        if t_us[0] < self._last_us:
            raise InputError(
                f"{self.path}: events must be added in time order, at or after the last event "
                f"already written ({self._last_us} us; this packet starts at {t_us[0]} us)"
            )
        store = self._dv.EventStore()
        push = store.push_back
        for args in zip(t_us.tolist(), x.tolist(), y.tolist(), np.asarray(on, bool).tolist()):
            push(*args)
        with wrap_errors(self.path, "aedat4", "write"):
            self._writer.writeEvents(store)
        self._last_us = int(t_us[-1])
        self.n_events += len(t_us)

    def add_frame(self, image, t_begin: float, t_end: float, *, timestamp: float | None = None) -> None:
        """Append a frame: `image` `[h, w]` or `[h, w, 3]` RGB, uint8 or float in [0, 1]
        (rounded to 8 bits); exposure `[t_begin, t_end]` s, frames in order of `t_begin`;
        `timestamp` None or `t_begin` (AEDAT4 frames carry their exposure begin)."""
        self._check_writing()
        k = self.n_frames
        img = np.asarray(image)
        if img.ndim == 3 and img.shape[2] == 1:
            img = img[..., 0]
        if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)) or img.size == 0:
            raise InputError(f"{self.path}: frame {k} must be [h, w] or [h, w, 3], got shape {img.shape}")
        if img.dtype.kind == "f":
            if not np.all(np.isfinite(img)) or img.min() < 0.0 or img.max() > 1.0:
                raise InputError(f"{self.path}: frame {k} is float but not finite in [0, 1]")
            img = np.round(img.astype(np.float64) * 255.0).astype(np.uint8)
        elif img.dtype != np.uint8:
            raise InputError(f"{self.path}: frame {k} has dtype {img.dtype}; AEDAT4 frames are 8-bit: uint8 or float in [0, 1]")
        if self._frame_shape is None:
            h, w = img.shape[:2]
            if w > self.frame_size[0] or h > self.frame_size[1]:
                raise InputError(
                    f"{self.path}: frame {k} is {w}x{h} px, larger than the frame stream's "
                    f"{self.frame_size[0]}x{self.frame_size[1]}: pass frame_size=({w}, {h})"
                )
            self._frame_shape = img.shape
        elif img.shape != self._frame_shape:
            raise InputError(f"{self.path}: frame {k} is {img.shape}, frame 0 is {self._frame_shape}")
        t0, t1 = float(t_begin), float(t_end)
        if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
            raise InputError(f"{self.path}: frame {k} needs finite times with t_end > t_begin, got [{t0}, {t1}] s")
        b_us, e_us = (int(v) for v in self._times_us([t0, t1], f"frame {k}'s exposure"))
        if e_us <= b_us:
            raise InputError(f"{self.path}: frame {k}'s exposure [{t0}, {t1}] s is under 1 us (AEDAT4 stores us)")
        if timestamp is not None and int(np.round(float(timestamp) * 1e6)) != b_us:
            raise InputError(
                f"{self.path}: frame {k}: AEDAT4 frames carry their exposure begin as timestamp; "
                f"got timestamp {float(timestamp)} s for an exposure beginning at {t0} s"
            )
        if b_us < self._last_frame_us:
            raise InputError(
                f"{self.path}: frame {k} begins at {b_us} us, before the previous frame "
                f"({self._last_frame_us} us): AEDAT4 frames must be added in order of exposure begin"
            )
        if img.ndim == 3:
            img = img[..., ::-1]  # RGB -> BGR, OpenCV's order, which dv-processing stores
        frame = self._dv.Frame(b_us, e_us - b_us, 0, 0, np.ascontiguousarray(img), self._dv.FrameSource.SENSOR)
        with wrap_errors(self.path, "aedat4", "write"):
            self._writer.writeFrame(frame)
        self._last_frame_us = b_us
        self.n_frames += 1

    def _finish(self) -> None:
        """Nothing to add: the writer's destructor writes the index (`_release`)."""


def _signature_of_init(cls) -> None:
    """Give `cls` the signature of its `__init__` (`RecordingWriter.__new__` only dispatches
    by suffix, and would otherwise be what `inspect.signature` and `help` show)."""
    sig = inspect.signature(cls.__init__)
    cls.__signature__ = sig.replace(parameters=list(sig.parameters.values())[1:])


_signature_of_init(RecordingWriter)
_signature_of_init(Aedat4RecordingWriter)


def write_aedat4_recording(path: PathLike, events: Events, images, begin: np.ndarray, end: np.ndarray,
                           stamps: np.ndarray | None, compression: str | None) -> None:
    """`write_recording` for `.aedat4` (`Aedat4RecordingWriter` has the rules): frames in
    order of exposure begin, each written after the events before its exposure end."""
    n = len(images)
    first = np.asarray(images[0]) if n else np.zeros((1, 1))
    frame_size = (first.shape[1], first.shape[0]) if first.ndim >= 2 else None
    order = np.argsort(begin, kind="stable")
    with Aedat4RecordingWriter(path, events.sensor_size, frame_size=frame_size, compression=compression) as w:
        t_us = w._times_us(events.t, "the events") if len(events) else np.empty(0, np.int64)
        on = events.p > 0
        done = 0
        for k in order:
            cut = max(done, int(np.searchsorted(events.t, end[k], side="left")))
            if cut > done:
                w._write_arrays(events.x[done:cut], events.y[done:cut], t_us[done:cut], on[done:cut])
                done = cut
            w.add_frame(images[k], begin[k], end[k], timestamp=None if stamps is None else stamps[k])
        if done < len(events):
            w._write_arrays(events.x[done:], events.y[done:], t_us[done:], on[done:])
