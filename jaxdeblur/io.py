"""Reading and writing events, APS frames and images (recordings streamed frame by frame:
`_recording.py`; helpers shared with it: `_files.py`).

Event formats (chosen by extension, or by `format=`):

| format | extension | stored time unit | sensor size |
|---|---|---|---|
| Event Camera Dataset text | `.txt`, `.csv` | s | a `# sensor_size W H` header line (our writer adds one), else max + 1 |
| numpy archive | `.npz` | `time_unit` array, else s | `sensor_size` array, else max + 1 |
| DSEC HDF5 | `.h5`, `.hdf5` with `events/{x,y,t,p}` | us, `t` relative to the `t_offset` dataset | `width`/`height` attributes, else max + 1 |
| flat HDF5 | `.h5`, `.hdf5` with `xs, ys, ts, ps` (at the root or in `events/`) | s | `width`/`height` attributes, or `sensor_resolution` read as `(height, width)`, else max + 1 |
| iniVation AEDAT4 | `.aedat4` (read through the `aedat` decoder; a recording with frames is written by `write_recording` through dv-processing, the `aedat4-write` extra) | us | the event stream's width/height |
| Prophesee RAW (EVT 2.0, 2.1, 3.0) and DAT | `.raw`, `.dat` (encoding from the `%` header; `_prophesee.py`) | us | `% geometry WxH`, `% format ...;width=;height=`, DAT `% Width`/`% Height` |
| HDF5 recording | `.h5`, `.hdf5`: DSEC events plus `frames/{images, exposure_begin_us, exposure_end_us, timestamp_us}` (layout in `_recording.py`; `write_recording`, `open_recording`) | us, relative to `t_offset` (frames too) | `width`/`height` attributes, else the frames' size |

Time-unit rule: `time_unit=` (one of s, ms, us, ns) wins; else a `time_unit` (or `units`)
attribute on the HDF5 time dataset; else the format's stored unit in the table. Returned
times are float64 seconds on the file's own clock (absolute where the file is absolute).
Absolute DSEC/AEDAT timestamps are ~1.6e15 us; as float64 seconds (~1.6e9 s) they keep a
resolution of about 0.24 us, below the sensors' 1 us tick, so nothing that matters is lost.

Every bad input raises `InputError` with a one-line message naming the file and the problem;
exceptions from h5py, aedat, zipfile or number parsing are wrapped into that form. All writers
are atomic (`atomic_write`): a temporary file in the target's directory, renamed into place on
success and removed on failure, so a failed write leaves neither a partial nor a stale file.
"""

import itertools
import pathlib
import re
import warnings
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from ._errors import InputError
from ._events import Events
from ._files import (
    PER_SECOND,
    PathLike as PathLike,
    RawEvents,
    aedat_image,
    atomic_write as atomic_write,
    check_declared,
    check_readable,
    check_sensor_size,
    choose_time_unit,
    clip_to_range,
    format_of,
    h5_layout,
    h5_slice,
    npy_declared_bytes,
    to_seconds,
    wrap_errors,
)
from ._recording import Frame as Frame, Frames as Frames, Recording, TriggerRecording, open_recording
from . import _prophesee
from ._prophesee import iter_events as iter_events, read_triggers as read_triggers


_EVENT_FORMATS = {
    ".txt": "txt",
    ".csv": "txt",
    ".npz": "npz",
    ".h5": "hdf5",
    ".hdf5": "hdf5",
    ".aedat4": "aedat4",
    **_prophesee.FORMATS,
}


# ------------------------------------------------------------------------------------------
# Event Camera Dataset text: `t x y p` per line


#: Text lines parsed at once (~7 MB of text): bounds the temporaries.
TEXT_LINES = 1 << 18
_SENSOR_HEADER = re.compile(rb"^\s*#.*?sensor[_ ]size[^\d]*(\d+)[^\d]+(\d+)")
_FIELDS = ("t", "x", "y", "p")


def _text_error(path: pathlib.Path, lines: list[bytes], line_no: int, comma: bool) -> InputError | None:
    """The first malformed line of a block, found line by line (slow, error path only)."""
    for k, line in enumerate(lines):
        content = line.split(b"#", 1)[0]
        fields = [f.strip() for f in content.split(b",")] if comma else content.split()
        if not content.strip():
            continue
        where = f"{path}: line {line_no + k}"
        if len(fields) != 4:
            return InputError(f"{where}: expected 4 columns 't x y p', found {len(fields)}")
        try:
            values = [float(f) for f in fields]
        except ValueError:
            bad = next(f for f in fields if not _is_number(f))
            return InputError(f"{where}: cannot read {bad.decode(errors='replace')!r} as a number")
        for name, v in zip(_FIELDS, values):
            if not np.isfinite(v):
                return InputError(f"{where}: {name} is NaN or inf")
        if values[1] != round(values[1]) or values[2] != round(values[2]):
            return InputError(f"{where}: x and y must be whole pixel coordinates")
        if values[3] not in (-1.0, 0.0, 1.0):
            return InputError(f"{where}: polarity must be 0/1 or -1/+1, found {fields[3].decode()}")
    return None


def _is_number(field: bytes) -> bool:
    try:
        float(field)
    except ValueError:
        return False
    return True


def _parse_text_lines(path: pathlib.Path, lines: list[bytes], line_no: int, comma: bool) -> np.ndarray:
    """`[m, 4]` float64 rows `t x y p` of a block of lines (comments and blank lines skipped)."""
    # np.loadtxt (a C parser) on blocks of lines: blocks keep memory flat (a whole file would
    # hold an [n, 4] float64), and loadtxt refuses a line whose column count differs, so a
    # short line cannot borrow from the next (timings: `docs/calibration.md#text-parsing-in-blocks`).
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "loadtxt: input contained no data")
        try:
            rows = np.loadtxt(
                lines, ndmin=2, comments="#", delimiter="," if comma else None, encoding="latin1"
            )
        except ValueError:
            rows = None
    if rows is not None and rows.size == 0:
        return np.empty((0, 4))
    if rows is not None and rows.shape[1] == 4:
        xyp = rows[:, 1:]
        if (
            np.all(np.isfinite(rows))
            and np.all(xyp == np.round(xyp))
            and np.all((rows[:, 3] >= -1) & (rows[:, 3] <= 1))
        ):
            return rows
    raise _text_error(path, lines, line_no, comma) or InputError(
        f"{path}: lines {line_no} to {line_no + len(lines) - 1}: cannot read as 't x y p' rows"
    )


def _read_text(path, time_unit, t_range) -> RawEvents:
    unit = choose_time_unit(time_unit, "s", path)
    # Count lines first so the final arrays are allocated once: peak memory is the arrays plus
    # one block's temporaries, not a list of parts plus their concatenation.
    n_max = 1
    with open(path, "rb") as f:
        while block := f.read(1 << 24):
            n_max += block.count(b"\n")
    t = np.empty(n_max, np.float64)
    x = np.empty(n_max, np.int32)
    y = np.empty(n_max, np.int32)
    p = np.empty(n_max, np.int8)
    n, line_no, sensor_size, comma = 0, 1, None, None
    with open(path, "rb") as f:
        while lines := list(itertools.islice(f, TEXT_LINES)):
            if comma is None:  # the first data line decides: comma or whitespace separated
                for line in lines:
                    if line.lstrip().startswith(b"#"):
                        if m := _SENSOR_HEADER.match(line):
                            sensor_size = (int(m[1]), int(m[2]))
                    elif line.strip():
                        comma = b"," in line
                        break
            rows = _parse_text_lines(path, lines, line_no, bool(comma))
            m_rows = rows.shape[0]
            t[n : n + m_rows] = rows[:, 0]
            x[n : n + m_rows] = rows[:, 1]
            y[n : n + m_rows] = rows[:, 2]
            p[n : n + m_rows] = rows[:, 3]
            n += m_rows
            line_no += len(lines)
    t = to_seconds(t[:n], unit)
    return clip_to_range(RawEvents(x[:n], y[:n], t, p[:n], sensor_size), t_range)


def _write_text(path: pathlib.Path, events: Events) -> None:
    # repr() of a Python float is the shortest string that reads back to the same float64, so
    # times round-trip exactly (numpy scalars would repr as "np.float64(...)": use tolist()).
    sep = "," if path.suffix.lower() == ".csv" else " "
    line = sep.join(["{!r}", "{}", "{}", "{}"]) + "\n"
    block = 100_000
    with open(path, "w") as f:
        f.write(f"# t[s]{sep}x{sep}y{sep}p(0/1)\n")
        f.write(f"# sensor_size {events.width} {events.height}\n")
        for i in range(0, len(events), block):
            sl = slice(i, i + block)
            cols = (
                events.t[sl].tolist(),
                events.x[sl].tolist(),
                events.y[sl].tolist(),
                (events.p[sl] > 0).astype(np.int8).tolist(),
            )
            f.write("".join(line.format(t, x, y, p) for t, x, y, p in zip(*cols)))


# ------------------------------------------------------------------------------------------
# npz: arrays x, y, t, p (+ sensor_size, time_unit)


def _npz_sensor_size(z) -> tuple[int, int] | None:
    if "sensor_size" not in z.files:
        return None
    w, h = np.asarray(z["sensor_size"]).ravel()[:2]
    return int(w), int(h)


def _npz_stored_unit(z) -> str:
    return str(z["time_unit"][()]) if "time_unit" in z.files else "s"


class _CheckedNpz:
    """An `NpzFile` whose members' declared sizes are checked against what the archive stores
    before numpy allocates them (numpy allocates the declared shape, then reads)."""

    def __init__(self, path: pathlib.Path, z):
        self.path, self._z, self.files = path, z, z.files

    def __getitem__(self, key: str):
        info = self._z.zip.getinfo(key if key in self._z.zip.namelist() else key + ".npy")
        with self._z.zip.open(info) as fp:
            declared = npy_declared_bytes(fp)
        stored = info.compress_size if info.compress_type else min(info.compress_size, info.file_size)
        check_declared(self.path, f"npz member {key!r}", declared, stored)
        return self._z[key]

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._z.close()


def _open_npz(path: pathlib.Path):
    z = np.load(path, allow_pickle=False)
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise InputError(f"{path}: is a single .npy array, expected an .npz archive of x, y, t, p")
    return _CheckedNpz(path, z)


def _read_npz(path, time_unit, t_range) -> RawEvents:
    with _open_npz(path) as z:
        missing = [k for k in ("x", "y", "t", "p") if k not in z.files]
        if missing:
            raise InputError(
                f"{path}: npz archive lacks arrays {', '.join(missing)} (has {', '.join(z.files)})"
            )
        unit = choose_time_unit(time_unit, _npz_stored_unit(z), path)
        t = z["t"]
        if t.dtype.kind not in "iuf":
            raise InputError(f"{path}: t must be numeric, got dtype {t.dtype}")
        raw = RawEvents(z["x"], z["y"], to_seconds(t.astype(np.float64), unit), z["p"], _npz_sensor_size(z))
    return clip_to_range(raw, t_range)


def _write_npz(path: pathlib.Path, events: Events) -> None:
    np.savez(
        path,
        x=events.x.astype(np.uint16 if max(events.sensor_size) <= 65536 else np.int32),
        y=events.y.astype(np.uint16 if max(events.sensor_size) <= 65536 else np.int32),
        t=events.t,
        p=events.p,
        sensor_size=np.array(events.sensor_size, np.int64),
        time_unit=np.array("s"),
    )


# ------------------------------------------------------------------------------------------
# HDF5: DSEC `events/{x,y,t,p}` (+ t_offset, ms_to_idx) and flat `xs, ys, ts, ps`


def _read_hdf5(path, time_unit, t_range) -> RawEvents:
    import h5py

    with h5py.File(path, "r") as f:
        lay = h5_layout(f, path)
        return h5_slice(path, lay, choose_time_unit(time_unit, lay.stored_unit, path), t_range)[0]


def _write_hdf5(path: pathlib.Path, events: Events) -> None:
    import h5py

    if max(events.sensor_size) > 65536:
        raise InputError(f"{path}: sensor {events.sensor_size} too large for uint16 coordinates")
    t_us = np.round(events.t * 1e6).astype(np.int64)
    t_offset = int(t_us[0])
    t_us -= t_offset
    # DSEC's index: ms_to_idx[k] = first event with t >= k ms (relative to t_offset).
    ms_to_idx = np.searchsorted(t_us, np.arange(0, t_us[-1] // 1000 + 2) * 1000, side="left")
    with h5py.File(path, "w") as f:
        g = f.create_group("events")
        g.create_dataset("x", data=events.x.astype(np.uint16))
        g.create_dataset("y", data=events.y.astype(np.uint16))
        g.create_dataset("t", data=t_us).attrs["time_unit"] = "us"
        g.create_dataset("p", data=(events.p > 0).astype(np.uint8))
        f.create_dataset("t_offset", data=np.int64(t_offset))
        f.create_dataset("ms_to_idx", data=ms_to_idx.astype(np.uint64))
        f.attrs["width"], f.attrs["height"] = events.sensor_size


# ------------------------------------------------------------------------------------------
# AEDAT4 (iniVation DV): events and APS frames, via the `aedat` decoder


def _decode_aedat4(path: pathlib.Path, *, want_events: bool, want_frames: bool, t_range_us=None):
    """One pass over an AEDAT4 file: (event packets, event sensor size, frame dicts, frame size).

    Only the first event stream and the first frame stream are read (a DAVIS has one each).
    `t_range_us` skips event packets wholly outside the range, so only what is kept is held.
    """
    import aedat

    decoder = aedat.Decoder(str(path))
    streams = decoder.id_to_stream()
    ev_ids = sorted(i for i, s in streams.items() if s["type"] == "events")
    fr_ids = sorted(i for i, s in streams.items() if s["type"] == "frame")
    ev_id = ev_ids[0] if ev_ids else None
    fr_id = fr_ids[0] if fr_ids else None
    packets, frames = [], []
    for packet in decoder:
        sid = packet["stream_id"]
        if want_events and sid == ev_id and "events" in packet:
            ev = packet["events"]
            if t_range_us is not None and len(ev) and (
                ev["t"][-1] < t_range_us[0] or ev["t"][0] >= t_range_us[1]
            ):
                continue
            packets.append(ev)
        elif want_frames and sid == fr_id and "frame" in packet:
            frames.append(packet["frame"])

    def size(sid):
        s = streams.get(sid, {})
        return (int(s["width"]), int(s["height"])) if "width" in s and "height" in s else None

    return packets, size(ev_id), frames, size(fr_id)


def _aedat_events(path, packets, sensor_size, time_unit) -> RawEvents:
    unit = choose_time_unit(time_unit, "us", path)
    n = sum(len(ev) for ev in packets)
    # Fill preallocated arrays packet by packet: no second full-size copy from concatenation.
    x = np.empty(n, np.int32)
    y = np.empty(n, np.int32)
    t = np.empty(n, np.float64)
    p = np.empty(n, np.bool_)
    i = 0
    for ev in packets:
        j = i + len(ev)
        x[i:j], y[i:j], t[i:j], p[i:j] = ev["x"], ev["y"], ev["t"], ev["on"]
        i = j
    return RawEvents(x, y, to_seconds(t, unit), p, sensor_size)


def _aedat_frames(path: pathlib.Path, frames: list, sensor_size) -> Frames:
    if not frames:
        raise InputError(f"{path}: the recording contains no APS frames")
    images = []
    for k, fr in enumerate(frames):
        images.append(aedat_image(path, k, fr["pixels"], images[0].shape if images else None))
    stamps = np.array(
        [(fr["t"], fr["exposure_begin_t"], fr["exposure_end_t"]) for fr in frames], np.float64
    ) / PER_SECOND["us"]
    # Frames come in file order; order them by time so callers can rely on it.
    order = np.argsort(stamps[:, 1], kind="stable")
    h, w = images[0].shape[:2]
    return Frames(
        images=np.stack(images)[order],
        exposure_begin=stamps[order, 1],
        exposure_end=stamps[order, 2],
        timestamps=stamps[order, 0],
        sensor_size=sensor_size or (w, h),
    )


def _read_aedat4(path, time_unit, t_range) -> RawEvents:
    t_range_us = None
    if t_range is not None:
        per_s = PER_SECOND[choose_time_unit(time_unit, "us", path)]
        # Packet skipping only: the exact cut is made in seconds afterwards (1 us of slack).
        t_range_us = (t_range[0] * per_s - 1, t_range[1] * per_s + 1)
    packets, ev_size, _, _ = _decode_aedat4(path, want_events=True, want_frames=False, t_range_us=t_range_us)
    return clip_to_range(_aedat_events(path, packets, ev_size, time_unit), t_range)


def _write_aedat4(path: pathlib.Path, events: Events) -> None:
    raise InputError(
        f"{path}: cannot write AEDAT4: the aedat package only decodes; write .h5, .npz or .txt "
        f"(write_recording writes AEDAT4 events with frames)"
    )


# ------------------------------------------------------------------------------------------
# Public event API


#: Event format -> reader `(path, time_unit, t_range) -> RawEvents`.
READERS: dict[str, Callable[..., RawEvents]] = {
    "txt": _read_text,
    "npz": _read_npz,
    "hdf5": _read_hdf5,
    "aedat4": _read_aedat4,
    "raw": _prophesee.read_raw,
    "dat": _prophesee.read_dat,
}
#: Event format -> writer `(path, events)`, called on `atomic_write`'s temporary path.
WRITERS: dict[str, Callable[[pathlib.Path, Events], None]] = {
    "txt": _write_text,
    "npz": _write_npz,
    "hdf5": _write_hdf5,
    "aedat4": _write_aedat4,
    "raw": _prophesee.write_refused,
    "dat": _prophesee.write_refused,
}
def _check_t_range(path, t_range):
    if t_range is None:
        return None
    try:
        t0, t1 = (float(v) for v in t_range)
    except (TypeError, ValueError):
        raise InputError(f"{path}: t_range must be a pair (t0, t1) in s, got {t_range!r}") from None
    if not (np.isfinite(t0) and np.isfinite(t1) and t1 > t0):
        raise InputError(f"{path}: t_range must be finite with t1 > t0, got ({t0}, {t1})")
    return t0, t1


def read_events(
    path: PathLike,
    *,
    time_unit: str | None = None,
    sensor_size: tuple[int, int] | None = None,
    t_range: tuple[float, float] | None = None,
    format: str | None = None,
) -> Events:
    """Read an event file into an `Events` packet (x, y px; t float64 s; p +1/-1).

    Args:
        path: `.txt`/`.csv`, `.npz`, `.h5`/`.hdf5`, `.aedat4`, or Prophesee `.raw`/`.dat` (see
            the module docstring).
        time_unit: the unit of the stored timestamps, one of "s", "ms", "us", "ns"; overrides
            the file's own (s for text and npz, us for DSEC HDF5 and AEDAT4).
        sensor_size: `(width, height)` px; overrides the file's. Where the file stores none
            (`stored_sensor_size` is None) it is inferred as the largest coordinates + 1,
            which undercounts a sensor whose last columns or rows saw no event: pass it.
        t_range: `(t0, t1)` in s on the returned clock: keep only `t0 <= t < t1`. HDF5 reads
            just that slice (binary search on the sorted time dataset); AEDAT4 skips packets
            outside it; Prophesee RAW resumes from a checkpoint before it and stops past it,
            DAT bisects; text and npz are parsed whole and then cut.
        format: "txt", "csv", "npz", "h5", "hdf5", "aedat4", "raw" or "dat", instead of the extension.

    Absolute timestamps (~1.6e9 s for DSEC/AEDAT) keep ~0.24 us resolution in float64.
    Unsorted timestamps are sorted with an `UnsortedEventsWarning` (the `Events` rule), except
    with `t_range` on HDF5, where the slice cannot be found and an `InputError` is raised.

    Raises:
        InputError: missing, unreadable, truncated or unknown file; no events (in `t_range`);
            NaN/inf; polarity not 0/1, -1/+1 or bool; events outside `sensor_size`.
    """
    path = check_readable(path)
    fmt = format_of(path, format, _EVENT_FORMATS, "event file")
    t_range = _check_t_range(path, t_range)
    sensor_size = check_sensor_size(path, sensor_size)
    with wrap_errors(path, fmt):
        raw = READERS[fmt](path, time_unit, t_range)
    if raw.t.ndim == 1 and raw.t.shape[0] == 0:  # other shapes: the Events check names them
        where = "" if t_range is None else f" with {t_range[0]!r} <= t < {t_range[1]!r} s"
        raise InputError(f"{path}: contains no events{where}")
    return Events(
        raw.x, raw.y, raw.t, raw.p, sensor_size if sensor_size is not None else raw.sensor_size,
        source=str(path),
    )


def write_events(path: PathLike, events: Events, *, format: str | None = None) -> None:
    """Write `events` atomically as text, npz or DSEC HDF5 (by extension or `format=`).

    - text: ECD layout `t x y p` (comma separated for `.csv`), t in s written as the shortest exact decimal (reads back to
      the same float64), p 0/1, with `# sensor_size W H` in the header.
    - npz: x, y (uint16), t (float64 s), p (+1/-1 int8), `sensor_size`, `time_unit="s"`.
    - HDF5: DSEC layout, `events/t` int64 us relative to the `t_offset` dataset (us), so the
      resolution is 1 us; x, y uint16, p uint8 0/1, `ms_to_idx`, and `width`/`height` attributes.
    - AEDAT4: refused (`InputError`): events alone; `write_recording` writes events with frames.
    """
    path = pathlib.Path(path)
    fmt = format_of(path, format, _EVENT_FORMATS, "event file")
    if not isinstance(events, Events):
        raise InputError(f"{path}: write_events needs an Events packet, got {type(events).__name__}")
    if fmt == "aedat4":
        _write_aedat4(path, events)
    if len(events) == 0:
        raise InputError(f"{path}: no events to write (an empty event file cannot be read back)")
    with atomic_write(path) as tmp, wrap_errors(path, fmt, "write"):
        WRITERS[fmt](tmp, events)


def stored_time_unit(path: PathLike, *, format: str | None = None) -> str:
    """The unit the file stores its timestamps in ("s", "ms", "us" or "ns"), without reading events.

    For a CLI that takes times in the file's own unit (e.g. `--exposure` in us for DSEC and
    AEDAT4, s for text). DSEC times count from `t_offset`; `read_events` adds it back.
    """
    path = check_readable(path)
    fmt = format_of(path, format, _EVENT_FORMATS, "event file")
    with wrap_errors(path, fmt):
        if fmt == "npz":
            with _open_npz(path) as z:
                return choose_time_unit(None, _npz_stored_unit(z), path)
        if fmt == "hdf5":
            import h5py

            with h5py.File(path, "r") as f:
                return choose_time_unit(None, h5_layout(f, path).stored_unit, path)
    return {"txt": "s", "aedat4": "us", "raw": "us", "dat": "us"}[fmt]


def stored_sensor_size(path: PathLike, *, format: str | None = None) -> tuple[int, int] | None:
    """The sensor size `(width, height)` px the file states, or None where it states none
    (`read_events` then infers the largest event coordinates + 1). Reads no events: the text
    header, the npz `sensor_size` array, the HDF5 attributes, the AEDAT4 stream description."""
    path = check_readable(path)
    fmt = format_of(path, format, _EVENT_FORMATS, "event file")
    with wrap_errors(path, fmt):
        if fmt == "txt":
            with open(path, "rb") as f:
                for line in f:
                    if not line.lstrip().startswith(b"#"):
                        if line.strip():
                            return None
                    elif m := _SENSOR_HEADER.match(line):
                        return int(m[1]), int(m[2])
            return None
        if fmt == "npz":
            with _open_npz(path) as z:
                return _npz_sensor_size(z)
        if fmt == "hdf5":
            import h5py

            with h5py.File(path, "r") as f:
                return h5_layout(f, path).sensor_size
        import aedat

        streams = aedat.Decoder(str(path)).id_to_stream()
        ev = [s for _, s in sorted(streams.items()) if s["type"] == "events"]
        return (int(ev[0]["width"]), int(ev[0]["height"])) if ev and "width" in ev[0] and "height" in ev[0] else None


def read_frames(path: PathLike) -> Frames:
    """APS frames of an AEDAT4 recording, with exposure begin/end (s), in time order."""
    path = check_readable(path)
    fmt = format_of(path, None, {".aedat4": "aedat4"}, "frame file")
    with wrap_errors(path, fmt):
        _, _, frames, fr_size = _decode_aedat4(path, want_events=False, want_frames=True)
        return _aedat_frames(path, frames, fr_size)


def read_recording(path: PathLike, *, sensor_size: tuple[int, int] | None = None) -> tuple[Events, Frames]:
    """Events and frames of a whole recording in memory: AEDAT4 (one pass over the file) or an
    HDF5 recording (`jaxdeblur.open_recording`'s layout). For long recordings, stream them
    instead: `open_recording(path).iter_frames()` holds a few frames' events at a time."""
    path = check_readable(path)
    fmt = format_of(path, None, {".aedat4": "aedat4", ".h5": "hdf5", ".hdf5": "hdf5"}, "recording")
    if fmt == "hdf5":
        with open_recording(path, sensor_size=sensor_size) as rec:
            return rec.read_all()
    with wrap_errors(path, fmt):
        packets, ev_size, frames, fr_size = _decode_aedat4(path, want_events=True, want_frames=True)
        raw = _aedat_events(path, packets, ev_size, None)
        fr = _aedat_frames(path, frames, fr_size)
    if raw.t.shape[0] == 0:
        raise InputError(f"{path}: contains no events")
    events = Events(raw.x, raw.y, raw.t, raw.p, sensor_size or raw.sensor_size, source=str(path))
    return events, fr


def open_trigger_recording(events: PathLike, frames_dir: PathLike, channel: int, *, invert: bool = False,
                           sensor_size: tuple[int, int] | None = None) -> Recording:
    """A recording from a Prophesee `.raw` event file and a folder of frame images whose
    exposures are the trigger edges on `channel` (`_recording.TriggerRecording`): frame files
    sorted by name, paired in order with (rising = begin, falling = end) edge pairs, or the
    reverse with `invert=True`. Usable wherever `open_recording`'s result is (`deblur_recording`).

    Raises:
        InputError: no edges on `channel`, unpaired edges, a frame count that differs from the
            number of exposures, a missing folder, frames of different shapes.
    """
    path = check_readable(events)
    return TriggerRecording(path, frames_dir, channel, invert=invert, sensor_size=sensor_size,
                            read_image=read_image, image_suffixes=frozenset(_IMAGE_READ))


# ------------------------------------------------------------------------------------------
# Images


class ImageInfo(NamedTuple):
    """What `write_image(..., like=info)` needs to write an image like the one read.

    Attributes:
        bit_depth: 8 or 16 (integer PNG/TIFF/npy), or "float" (float TIFF or npy).
        channels: 1 (grey) or 3 (RGB).
    """

    bit_depth: int | str
    channels: int


_IMAGE_READ = {".png": "cv", ".tif": "cv", ".tiff": "cv", ".jpg": "cv", ".jpeg": "cv", ".bmp": "cv", ".npy": "npy"}
_EIGHT_BIT_ONLY = (".jpg", ".jpeg", ".bmp")


def _image_from_array(path: pathlib.Path, arr: np.ndarray, bgr: bool) -> tuple[np.ndarray, ImageInfo]:
    """Validate and normalise a decoded array to float32 `[h, w]` or `[h, w, 3]` in [0, 1]."""
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    if arr.ndim == 3 and arr.shape[2] == 2:  # grey + alpha
        arr = arr[..., 0]
    if arr.ndim == 3 and arr.shape[2] == 4:  # RGBA: alpha is dropped, the colour kept
        arr = arr[..., :3]
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)) or arr.size == 0:
        raise InputError(
            f"{path}: image must be [h, w] or [h, w, 1|3|4] and non-empty, got shape {arr.shape}"
        )
    channels = 1 if arr.ndim == 2 else 3
    if arr.dtype == np.uint8 or arr.dtype == np.uint16:
        info = ImageInfo(8 if arr.dtype == np.uint8 else 16, channels)
        image = arr.astype(np.float32) / np.float32(np.iinfo(arr.dtype).max)
    elif arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{path}: image contains NaN or inf")
        lo, hi = float(arr.min()), float(arr.max())
        if lo < 0.0 or hi > 1.0:
            raise InputError(
                f"{path}: float image values must lie in [0, 1], found [{lo:g}, {hi:g}] "
                f"(scale it, e.g. divide by 255)"
            )
        info = ImageInfo("float", channels)
        image = arr.astype(np.float32)
    else:
        raise InputError(f"{path}: image has dtype {arr.dtype}; expected uint8, uint16 or float")
    if bgr and channels == 3:
        image = image[..., ::-1]
    return np.ascontiguousarray(image), info


def read_image(path: PathLike) -> tuple[np.ndarray, ImageInfo]:
    """Read an image as float32 `[h, w]` (grey) or `[h, w, 3]` (RGB) in [0, 1], and its `ImageInfo`.

    PNG/TIFF (8- and 16-bit, grey or RGB; float TIFF), JPEG/BMP (8-bit) via OpenCV, colour
    converted from OpenCV's BGR to RGB; `.npy` arrays (float in [0, 1], or uint8/uint16).
    An alpha channel is dropped (RGBA -> RGB, grey+alpha -> grey).
    """
    path = check_readable(path)
    kind = format_of(path, None, _IMAGE_READ, "image")
    if kind == "npy":
        try:
            with open(path, "rb") as fp:
                if fp.read(6) == b"\x93NUMPY":  # else np.load says what it is (an npz, text)
                    fp.seek(0)
                    declared = npy_declared_bytes(fp)
                    check_declared(path, "the .npy header", declared, path.stat().st_size - fp.tell())
            arr = np.load(path, allow_pickle=False)
        except InputError:
            raise
        except (ValueError, OSError, EOFError) as err:
            raise InputError(f"{path}: not a readable .npy array ({str(err).splitlines()[0]})") from err
        if not isinstance(arr, np.ndarray):
            raise InputError(f"{path}: is an .npz archive, expected a single .npy array")
        return _image_from_array(path, arr, bgr=False)
    import cv2

    data = np.fromfile(path, np.uint8)
    if data[:8].tobytes() == b"\x89PNG\r\n\x1a\n" and data.size >= 26:
        # IHDR: width, height, bit depth, colour type. OpenCV allocates the declared image
        # before it decodes a row: a corrupt size must not become that allocation.
        w, h = (int.from_bytes(data[k : k + 4].tobytes(), "big") for k in (16, 20))
        check_declared(path, "the PNG header", w * h * 8, data.size)
    # imdecode on bytes rather than imread: imread fails silently on some paths (non-ASCII).
    try:
        arr = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    except cv2.error as err:
        detail = " ".join(str(err).split())[-160:]
        raise InputError(f"{path}: not a readable image ({detail})") from None
    if arr is None:
        raise InputError(f"{path}: not a readable image (corrupt, truncated or unsupported)")
    return _image_from_array(path, arr, bgr=True)


def write_image(path: PathLike, image, *, like: ImageInfo | None = None) -> None:
    """Write a float image (`[h, w]` or `[h, w, 3]`, values clipped to [0, 1]) atomically.

    `like` (the `ImageInfo` from `read_image`) fixes the bit depth and channels, so the output
    keeps the input's: 8/16-bit stays 8/16-bit; a float input is written as float TIFF, or
    16-bit PNG (PNG has no float). Without `like`: 8-bit, the image's own channels. `.npy`
    output is always float32 (keeping `like`'s channels). JPEG/BMP are 8-bit only.
    """
    path = pathlib.Path(path)
    format_of(path, None, _IMAGE_READ, "image")
    ext = path.suffix.lower()
    img = np.asarray(image, dtype=np.float32)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)) or img.size == 0:
        raise InputError(f"{path}: image to write must be [h, w] or [h, w, 3], got shape {img.shape}")
    if not np.all(np.isfinite(img)):
        raise InputError(f"{path}: image to write contains NaN or inf")
    img = np.clip(img, 0.0, 1.0)
    channels = like.channels if like is not None else (1 if img.ndim == 2 else 3)
    if channels == 1 and img.ndim == 3:
        img = img @ np.array([0.299, 0.587, 0.114], np.float32)  # ITU-R BT.601 luma, as OpenCV
    elif channels == 3 and img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)

    depth = like.bit_depth if like is not None else 8
    if ext == ".npy":
        with atomic_write(path) as tmp:
            np.save(tmp, img)
        return
    if depth == "float" and ext not in (".tif", ".tiff"):
        depth = 16
    if ext in _EIGHT_BIT_ONLY and depth != 8:
        raise InputError(f"{path}: {ext} holds 8-bit images only; this image is {depth}-bit (use .png or .tif)")
    if depth == 8:
        out = np.round(img * 255).astype(np.uint8)
    elif depth == 16:
        out = np.round(img * 65535).astype(np.uint16)
    elif depth == "float":
        out = img
    else:
        raise InputError(f"{path}: bit depth must be 8, 16 or 'float', got {depth!r}")
    import cv2

    if out.ndim == 3:
        out = np.ascontiguousarray(out[..., ::-1])  # RGB -> OpenCV's BGR
    ok, buf = cv2.imencode(ext, out)
    if not ok:
        raise InputError(f"{path}: OpenCV could not encode a {out.dtype} {out.shape} image as {ext}")
    with atomic_write(path) as tmp:
        buf.tofile(tmp)


__all__ = [
    "Frame",
    "Frames",
    "ImageInfo",
    "atomic_write",
    "read_events",
    "read_frames",
    "read_image",
    "iter_events",
    "open_trigger_recording",
    "read_recording",
    "stored_sensor_size",
    "read_triggers",
    "stored_time_unit",
    "write_events",
    "write_image",
]
