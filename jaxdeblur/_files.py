"""File-level helpers shared by the event readers (`io.py`) and the recording reader
(`_recording.py`): path checks, format and time-unit choice, atomic writes, the HDF5 event
layout and its binary search, AEDAT4 frame pixels, and the wrapping of library errors into
one-line `InputError`s. Formats and rules: `jaxdeblur.io`'s module docstring and
`docs/contract.md`.
"""

import contextlib
import math
import os
import pathlib
import secrets
import struct
import zipfile
import zlib
from collections.abc import Iterator
from typing import NamedTuple

import numpy as np

from ._errors import InputError


#: A file path as the readers and writers accept it.
PathLike = str | os.PathLike

#: Ticks per second of each time unit. Divisors, not factors: `t / 1e6` is correctly rounded,
#: `t * 1e-6` is not (1e-6 is inexact).
PER_SECOND = {"s": 1.0, "ms": 1e3, "us": 1e6, "ns": 1e9}


def check_readable(path: PathLike) -> pathlib.Path:
    """The path, once it is known to be a readable regular file."""
    path = pathlib.Path(path)
    try:
        with open(path, "rb"):
            pass
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, not a file") from None
    except PermissionError:
        raise InputError(f"{path}: permission denied (cannot read the file)") from None
    except OSError as err:
        raise InputError(f"{path}: cannot open the file ({err.strerror or err})") from None
    return path


def format_of(path: pathlib.Path, format: str | None, table: dict[str, str], what: str) -> str:
    """The format name, from `format=` (with or without a dot) or the file's extension."""
    key = ("." + format.lower().lstrip(".")) if format is not None else path.suffix.lower()
    if key not in table:
        known = ", ".join(sorted(table))
        given = f"format {format!r}" if format is not None else f"extension {path.suffix!r}"
        raise InputError(f"{path}: unknown {what} {given}; known: {known}")
    return table[key]


def choose_time_unit(time_unit: str | None, stored: str, path: pathlib.Path) -> str:
    """The time unit to read with: `time_unit` if given, else the file's `stored` one; an
    `InputError` naming `path` unless it is one of s, ms, us, ns."""
    unit = stored if time_unit is None else time_unit
    if unit not in PER_SECOND:
        raise InputError(
            f"{path}: time unit must be one of s, ms, us, ns, got {unit!r}"
            + ("" if time_unit is not None else " (stored in the file)")
        )
    return unit


@contextlib.contextmanager
def atomic_write(path: PathLike) -> Iterator[pathlib.Path]:
    """Write a file atomically: yields a temporary path beside `path`, renamed onto it on success.

    The temporary name keeps `path`'s suffix (numpy, OpenCV and h5py choose formats by it) and
    starts with a dot. On any exception the temporary file is removed and the target is left
    as it was (absent, or its previous content). Usage:

        with atomic_write("out.png") as tmp:
            cv2.imwrite(str(tmp), image)
    """
    path = pathlib.Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a directory, cannot write a file there")
    while True:
        tmp = path.with_name(f".{path.stem}.tmp-{secrets.token_hex(4)}{path.suffix}")
        try:
            # os.open with 0o666 lets the umask set the mode a plain open() would give
            # (tempfile.mkstemp would leave the final file at 0o600).
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            break
        except FileExistsError:
            continue
        except FileNotFoundError:
            raise InputError(f"{path}: output directory {path.parent} does not exist") from None
        except PermissionError:
            raise InputError(f"{path}: permission denied (cannot write in {path.parent})") from None
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        raise


class RawEvents(NamedTuple):
    """Arrays as a reader produced them: t already float64 seconds, p in its file encoding."""

    x: np.ndarray
    y: np.ndarray
    t: np.ndarray
    p: np.ndarray
    sensor_size: tuple[int, int] | None


def clip_to_range(raw: RawEvents, t_range: tuple[float, float] | None) -> RawEvents:
    """Events with `t0 <= t < t1` (s); a boolean mask, so unsorted files work too."""
    if t_range is None:
        return raw
    keep = (raw.t >= t_range[0]) & (raw.t < t_range[1])
    if keep.all():
        return raw
    return RawEvents(raw.x[keep], raw.y[keep], raw.t[keep], raw.p[keep], raw.sensor_size)


def to_seconds(t: np.ndarray, unit: str, offset: float = 0.0) -> np.ndarray:
    """`(t + offset) / per_second` as float64, in place where `t` is already a float64 copy."""
    t = np.asarray(t, dtype=np.float64)
    if offset:
        t += offset
    if unit != "s":
        t /= PER_SECOND[unit]
    return t


BISECT_BLOCK = 4096  # below this many candidates, read the block and search in memory


class H5Layout(NamedTuple):
    """The event datasets of an open HDF5 file (DSEC `events/{x,y,t,p}` or flat `xs, ys, ts,
    ps`), their stored time unit and offset, the sensor size `(width, height)` px and DSEC's
    millisecond index where the file has one."""

    x: "h5py.Dataset"  # noqa: F821
    y: "h5py.Dataset"  # noqa: F821
    t: "h5py.Dataset"  # noqa: F821
    p: "h5py.Dataset"  # noqa: F821
    stored_unit: str
    offset: float  # added to the stored t, in the stored unit
    sensor_size: tuple[int, int] | None
    ms_to_idx: "h5py.Dataset | None" = None  # noqa: F821  (DSEC: first event with t >= k ms)


def h5_layout(f, path: pathlib.Path) -> H5Layout:
    """The `H5Layout` of the open `h5py.File` `f`; an `InputError` naming `path` when it holds
    no event datasets or datasets of different shapes."""
    import h5py

    events = f.get("events")
    events = events if isinstance(events, h5py.Group) else None
    if events is not None and all(k in events for k in ("x", "y", "t", "p")):
        ds = [events[k] for k in ("x", "y", "t", "p")]
        default_unit = "us"
        offset = h5_t_offset(f, path)
    else:
        group = next(
            (g for g in (f, events) if g is not None and all(k in g for k in ("xs", "ys", "ts", "ps"))),
            None,
        )
        if group is None:
            found = ", ".join(sorted(f.keys())) or "nothing"
            raise InputError(
                f"{path}: no event datasets: expected events/{{x,y,t,p}} (DSEC) or xs, ys, ts, ps; "
                f"found {found}"
            )
        ds = [group[k] for k in ("xs", "ys", "ts", "ps")]
        default_unit, offset = "s", 0.0
    for d in ds:
        if not isinstance(d, h5py.Dataset):
            raise InputError(f"{path}: {d.name} is a group, expected an event dataset")
        if d.dtype.kind not in "iufb":
            raise InputError(f"{path}: {d.name} must be numeric, got dtype {d.dtype}")
        h5_check_storage(path, d)
    lengths = {d.shape for d in ds}
    if len(lengths) != 1 or len(next(iter(lengths))) != 1:
        shapes = ", ".join(f"{d.name} {d.shape}" for d in ds)
        raise InputError(f"{path}: event datasets must be 1-D and of one length, got {shapes}")
    stored = ds[2].attrs.get("time_unit", ds[2].attrs.get("units", default_unit))
    stored = stored.decode() if isinstance(stored, bytes) else str(stored)
    ms = f.get("ms_to_idx") if default_unit == "us" else None
    ms = ms if isinstance(ms, h5py.Dataset) and ms.ndim == 1 and ms.shape[0] >= 2 else None
    return H5Layout(*ds, stored, offset, h5_sensor_size(f, events), ms)


def h5_t_offset(f, path: pathlib.Path) -> float:
    """DSEC's `t_offset` (a scalar dataset, stored unit), 0 where there is none."""
    import h5py

    if "t_offset" not in f:
        return 0.0
    ds = f["t_offset"]
    if not isinstance(ds, h5py.Dataset) or ds.size != 1 or ds.dtype.kind not in "iuf":
        shape = getattr(ds, "shape", "a group")
        raise InputError(f"{path}: t_offset must be one number, got {shape} {getattr(ds, 'dtype', '')}")
    value = float(ds[()].ravel()[0]) if ds.shape else float(ds[()])
    if not math.isfinite(value):
        raise InputError(f"{path}: t_offset is NaN or inf")
    return value


def h5_sensor_size(f, events) -> tuple[int, int] | None:
    """`(width, height)` px from the root's or the `events` group's attributes, else None."""
    for attrs in (f.attrs, events.attrs if events is not None else {}):
        if "width" in attrs and "height" in attrs:
            return int(attrs["width"]), int(attrs["height"])
        if "sensor_resolution" in attrs:
            # The convention of the xs/ys/ts/ps tools (event_cnn_minimal and kin): (height, width).
            h, w = np.asarray(attrs["sensor_resolution"]).ravel()[:2]
            return int(w), int(h)
    return None


def h5_first_at_least(ds, value: float, lo: int, hi: int) -> int:
    """Smallest `i` in `[lo, hi]` with `ds[i] >= value`, for a sorted dataset.

    Bisects on single elements (h5py reads just those, decompressing at most one chunk each)
    until a small block remains, then reads that block once. O(log n) reads, no full load.
    """
    while hi - lo > BISECT_BLOCK:
        mid = (lo + hi) // 2
        if ds[mid] < value:
            lo = mid + 1
        else:
            hi = mid
    return lo + int(np.searchsorted(ds[lo:hi], value, side="left"))


def h5_first_at_least_indexed(lay: H5Layout, value: float, lo: int, n: int) -> int:
    """`h5_first_at_least` on `lay.t`, narrowed by DSEC's `ms_to_idx` where it has one.

    The index gives the answer's millisecond bracket in two reads, instead of ~2 log2(n / 4096)
    for the bisection. It is checked against the times it brackets; where it disagrees (a
    foreign file with a stale index) the plain bisection answers.
    """
    ms = lay.ms_to_idx
    k = math.floor(value / 1000.0) if math.isfinite(value) else -1
    if ms is not None and 0 <= k < ms.shape[0] - 1:
        a, b = (int(v) for v in ms[k : k + 2])
        a = max(a, lo)
        if a <= b <= n and b - a <= 16 * BISECT_BLOCK:
            i0 = max(a - 1, 0)
            block = lay.t[i0 : min(b + 1, n)]
            i = i0 + int(np.searchsorted(block, value, side="left"))
            # the answer iff it lies in the bracket and the times on either side agree
            if (
                a <= i <= b
                and (i == 0 or block[i - 1 - i0] < value)
                and (i == n or block[i - i0] >= value)
            ):
                return i
    return h5_first_at_least(lay.t, value, lo, n)


def h5_slice(path: pathlib.Path, lay: H5Layout, unit: str, t_range, lo: int = 0) -> tuple[RawEvents, int]:
    """The events of an open HDF5 layout with `t0 <= t < t1` (s), or all of them (`t_range=None`),
    and the index of the first one in the datasets.

    `lo` is a known lower bound on the slice's first index (a recording read in time order
    passes the previous frame's start, so the bisection covers only what lies ahead).
    """
    n = lay.t.shape[0]
    lo, hi = (lo, n) if t_range is not None else (0, n)
    if t_range is not None and n:
        per_s = PER_SECOND[unit]
        # Search in the stored unit, widened by a few ulps on each side, then cut exactly
        # in seconds below: the rounding to the stored unit and back need not agree.
        stored = []
        for t_s in t_range:
            slack = 8 * (np.spacing(abs(t_s * per_s)) + np.spacing(abs(lay.offset)))
            stored.append((t_s * per_s - lay.offset, slack))
        if lay.ms_to_idx is not None and unit == lay.stored_unit == "us":
            lo = h5_first_at_least_indexed(lay, stored[0][0] - stored[0][1], lo, n)
            hi = h5_first_at_least_indexed(lay, stored[1][0] + stored[1][1], lo, n)
        else:
            lo = h5_first_at_least(lay.t, stored[0][0] - stored[0][1], lo, n)
            hi = h5_first_at_least(lay.t, stored[1][0] + stored[1][1], lo, n)
    t = to_seconds(lay.t[lo:hi].astype(np.float64), unit, lay.offset) if hi > lo else np.empty(0)
    if t_range is not None:
        if np.any(t[1:] < t[:-1]):
            raise InputError(
                f"{path}: timestamps are not sorted, so a t_range cannot be found by binary "
                f"search; read the whole file (it will be sorted) and slice it"
            )
        i0, i1 = np.searchsorted(t, t_range, side="left")
        lo, hi, t = lo + i0, lo + i1, t[i0:i1]
    if hi <= lo:  # nothing to read
        return RawEvents(np.empty(0, np.int32), np.empty(0, np.int32), t, np.empty(0, np.int8), lay.sensor_size), lo
    x = lay.x[lo:hi].astype(np.int32)
    y = lay.y[lo:hi].astype(np.int32)
    p = lay.p[lo:hi]
    return RawEvents(x, y, t, p, lay.sensor_size), lo


def aedat_image(path: pathlib.Path, k: int, pixels, shape: tuple[int, ...] | None) -> np.ndarray:
    """Frame `k`'s pixels as float32 `[h, w]` or `[h, w, 3]` in [0, 1] (`shape`: frame 0's, to match)."""
    pix = np.asarray(pixels)
    if pix.ndim == 3 and pix.shape[2] == 4:  # RGBA: the alpha of an APS frame carries nothing
        pix = pix[..., :3]
    if pix.ndim == 3 and pix.shape[2] == 1:
        pix = pix[..., 0]
    if not (pix.ndim == 2 or (pix.ndim == 3 and pix.shape[2] == 3)):
        raise InputError(f"{path}: frame {k} has unsupported pixel shape {pix.shape}")
    if shape is not None and pix.shape != shape:
        raise InputError(
            f"{path}: frame {k} is {pix.shape}, frame 0 is {shape} (ROI frames are not supported)"
        )
    scale = np.float32(np.iinfo(pix.dtype).max) if pix.dtype.kind in "ui" else np.float32(1.0)
    return pix.astype(np.float32) / scale


#: Format key -> the name `wrap_errors` uses in its messages.
FORMAT_NAMES = {"txt": "text", "npz": "npz", "hdf5": "HDF5", "aedat4": "AEDAT4", "raw": "Prophesee RAW",
                "dat": "Prophesee DAT"}


@contextlib.contextmanager
def wrap_errors(path: pathlib.Path, fmt: str, doing: str = "read"):
    """Turn library exceptions into a one-line InputError naming the file."""
    try:
        yield
    except InputError:
        raise
    except MemoryError:
        raise InputError(f"{path}: cannot {doing} as {FORMAT_NAMES[fmt]}: it declares more data than fits in memory; corrupt?") from None
    except (OSError, RuntimeError, ValueError, KeyError, EOFError, zipfile.BadZipFile, TypeError, IndexError,
            OverflowError, NotImplementedError, zlib.error, struct.error) as err:
        # TypeError/IndexError: a dataset or member of another dtype or shape than the format's
        # (a compound t, a 0-d sensor_size); zlib/struct: a corrupt compressed or packed field.
        detail = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        kind = FORMAT_NAMES[fmt]
        raise InputError(f"{path}: cannot {doing} as {kind} ({detail}); truncated or corrupt?") from err
    except BaseException as err:
        # the aedat decoder (Rust) reports a corrupt packet as a panic, a BaseException
        if type(err).__name__ != "PanicException":
            raise
        detail = " ".join(str(err).split())[:160]
        raise InputError(f"{path}: cannot {doing} as {FORMAT_NAMES[fmt]} (decoder panic: {detail}); truncated or corrupt?") from None


def check_sensor_size(path: pathlib.Path, sensor_size) -> tuple[int, int] | None:
    """`sensor_size=` as `(width, height)` positive whole px, or None; an `InputError` naming
    `path` otherwise."""
    if sensor_size is None:
        return None
    try:
        w, h = sensor_size
        ok = all(float(v) == int(v) and int(v) > 0 for v in (w, h))
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise InputError(f"{path}: sensor_size must be (width, height), two positive whole px, got {sensor_size!r}")
    return int(w), int(h)


def inferred_size_note(name, events) -> str:
    """What was inferred from what, for a file that stores no sensor size (its `Events` then
    have the largest event coordinates + 1 as their size)."""
    return (f"{name} stores no sensor size; inferred {events.width}x{events.height} "
            f"from the largest event coordinates")


def sensor_for_frame(events, frame_hw: tuple[int, int], scale: float) -> tuple[int, int] | None:
    """The event sensor size `(width, height)` px that the frame `frame_hw = (h, w)` px at
    `scale` frame px per event px implies, when every event fits inside it; else None.

    For event files that store no sensor size: their largest coordinates + 1 undercount a
    sensor whose last columns or rows saw no event, while the frame shows the whole sensor.
    """
    fh, fw = (int(v) for v in frame_hw)
    w, h = round(fw / scale), round(fh / scale)
    if w < 1 or h < 1 or (round(h * scale), round(w * scale)) != (fh, fw):
        return None
    if len(events) and (int(events.x.max()) >= w or int(events.y.max()) >= h):
        return None
    return w, h


#: Most bytes one stored byte may decode to: deflate's limit is ~1032:1 (gzip in HDF5, zip
#: members, PNG); a declared size beyond this many times what the file holds is a corrupt count.
MAX_EXPANSION = 1100


def check_declared(path: pathlib.Path, what: str, declared: int, stored: int) -> None:
    """An `InputError` when `what` declares `declared` bytes but the file holds only `stored`
    for it (after the most any compression expands): a huge count must not become a huge
    allocation."""
    if declared > MAX_EXPANSION * stored + (1 << 20):
        raise InputError(
            f"{path}: {what} declares {declared} bytes of data but the file stores {stored}; "
            f"truncated or corrupt?"
        )


def npy_declared_bytes(fp) -> int:
    """Bytes of data an `.npy` stream's header declares (reads the header from `fp`)."""
    import numpy.lib.format as npf

    try:
        version = npf.read_magic(fp)
        if version not in ((1, 0), (2, 0), (3, 0)):
            raise ValueError(f"unsupported .npy format version {version}")
        read = npf.read_array_header_1_0 if version == (1, 0) else npf.read_array_header_2_0
        shape, _, dtype = read(fp)
        return math.prod(shape) * dtype.itemsize
    except ValueError:
        raise
    except Exception as err:  # noqa: BLE001 -- numpy parses the header dict with tokenize/ast
        raise ValueError(f"corrupt .npy header ({type(err).__name__})") from None


def h5_check_storage(path: pathlib.Path, ds) -> None:
    """`check_declared` for an HDF5 dataset: its shape's bytes against the storage it has
    (a dataset resized to a huge length, its chunks never written, stores nothing)."""
    declared = int(np.prod(ds.shape, dtype=np.float64) * ds.dtype.itemsize) if ds.shape else ds.dtype.itemsize
    if declared > (1 << 20):
        check_declared(path, ds.name, declared, int(ds.id.get_storage_size()))

