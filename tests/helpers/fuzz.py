"""Mutated files for the reader fuzz tests (`tests/test_fuzz.py`) and benchmark
(`benchmarks/fuzz_readers.py`).

A case is a seed format (a small valid file written here) and a list of mutations: byte-level
(`truncate`, `flip`, `fill`, `insert`) on any file, or structural, applied through the format's
own library (an HDF5 dataset dropped, recast, reshaped or declared huge; an npz member replaced;
a text line or header changed; an `.npy` header declaring another shape) or its byte layout (a
Prophesee `%` header line changed, RAW words of an unknown type, a time high going backwards,
coordinates past the geometry or trigger edges; a RAW file cut mid-word; DAT type/size bytes or
records changed). `run_case` reads the result with the package's public reader and classifies
it: "read" (and the result is valid), "InputError" (one line), or "other" (any other exception,
a result that is not valid, or more memory than the bound) -- the last is a reader bug.
"""

import contextlib
import pathlib
import struct
import time
import tracemalloc
import warnings
import zlib

import h5py
import numpy as np

from jaxdeblur import Events, InputError, UnsortedEventsWarning, read_events, read_image, write_events, write_image
from jaxdeblur import write_recording
from jaxdeblur import _prophesee, open_recording, open_trigger_recording, read_triggers
from jaxdeblur.io import iter_events

from . import prophesee as hp
from .checks import events_equal

# ------------------------------------------------------------------------------------------
# Seeds


def _events(n=400, size=(40, 30), seed=0) -> Events:
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, 50_000, n)) / 1e6
    return Events(rng.integers(0, size[0], n), rng.integers(0, size[1], n), t, rng.integers(0, 2, n), size)


def seed_file(fmt: str, d: pathlib.Path) -> pathlib.Path:
    """A small valid file of format `fmt` (one of `FORMATS`) in `d`."""
    ev = _events()
    if fmt in ("txt", "csv", "npz"):
        path = d / f"seed.{fmt}"
        write_events(path, ev)
    elif fmt == "npz_compressed":
        path = d / "seed.npz"
        np.savez_compressed(path, x=ev.x, y=ev.y, t=ev.t, p=ev.p, sensor_size=np.array(ev.sensor_size))
    elif fmt == "h5_dsec":
        path = d / "seed.h5"
        write_events(path, ev)
    elif fmt == "h5_flat":
        path = d / "seed.h5"
        with h5py.File(path, "w") as f:
            f["xs"], f["ys"], f["ts"], f["ps"] = ev.x.astype(np.uint16), ev.y.astype(np.uint16), ev.t, ev.p
            f.attrs["sensor_resolution"] = (ev.height, ev.width)
    elif fmt == "h5_recording":
        path = d / "seed.h5"
        images = np.random.default_rng(1).integers(0, 256, (3, 30, 40), dtype=np.uint8)
        write_recording(path, ev, images, [0.005, 0.02, 0.035], [0.012, 0.027, 0.042])
    elif fmt == "png":
        path = d / "seed.png"
        write_image(path, np.random.default_rng(2).random((12, 16, 3), np.float32))
    elif fmt == "npy":
        path = d / "seed.npy"
        np.save(path, np.random.default_rng(3).random((12, 16), np.float32))
    elif fmt in PROPHESEE:
        path = d / ("seed.dat" if fmt == "dat" else "seed.raw")
        path.write_bytes(_prophesee_bytes(fmt))
    else:
        raise ValueError(fmt)
    return path


#: Prophesee seeds: RAW in each encoding (with trigger edges), and DAT.
PROPHESEE = ("raw_evt2", "raw_evt21", "raw_evt3", "dat")
#: Sensor size of the Prophesee seeds, px (width, height).
PROPHESEE_SIZE = (64, 48)
#: Trigger edges of the RAW seeds `(t_us, channel, value)`: on channel `TRIGGER_CHANNEL`, two
#: exposures (10-20 ms, 30-40 ms); channel 1 carries an unrelated edge.
PROPHESEE_TRIGGERS = ((10_000, 15_000, 20_000, 30_000, 40_000), (0, 1, 0, 0, 0), (1, 1, 0, 1, 0))
TRIGGER_CHANNEL = 0


def _prophesee_bytes(fmt: str) -> bytes:
    """A seed file's bytes: 3000 events over 5-60 ms, encoded by the spec-based encoders of
    `tests/helpers/prophesee.py` (RAW headers give the geometry, DAT the `Width`/`Height` lines)."""
    rng = np.random.default_rng(4)
    n = 3000
    ev = hp.canonical(rng.integers(0, PROPHESEE_SIZE[0], n), rng.integers(0, PROPHESEE_SIZE[1], n),
                      np.sort(rng.integers(5_000, 60_000, n)), rng.integers(0, 2, n))
    if fmt == "dat":
        return hp.encode_dat(*ev, PROPHESEE_SIZE)
    encoder = hp.ENCODERS[fmt.removeprefix("raw_")]
    return encoder(*ev, PROPHESEE_SIZE, triggers=tuple(np.array(a) for a in PROPHESEE_TRIGGERS))


#: Seed formats made here (AEDAT4 has no writer: the benchmark seeds it from real files).
FORMATS = ("txt", "csv", "npz", "npz_compressed", "h5_dsec", "h5_flat", "h5_recording", "png", "npy", *PROPHESEE)

# ------------------------------------------------------------------------------------------
# Mutations. Each is a tuple: (name, *parameters), parameters in [0, 1) or small ints, so
# hypothesis and a numpy RNG can both draw them.

BYTE_OPS = ("truncate", "flip", "fill", "insert")
HUGE = (1 << 62, 1 << 40, 1 << 31, -1, -(1 << 31), 0)


def apply_bytes(data: bytes, op: tuple) -> bytes:
    name, a, b, c = op
    n = len(data)
    i = min(int(a * n), max(n - 1, 0))
    if name == "truncate":
        return data[:i]
    if name == "flip":
        return data[:i] + bytes([data[i] ^ (1 + c % 255)]) + data[i + 1:] if n else data
    if name == "fill":  # 0xFF.. or 0x00.. runs: huge counts, negative sizes, zeroed headers
        k = 1 + int(b * 16)
        return data[:i] + bytes([0xFF if c % 2 else 0x00]) * k + data[i + k:]
    if name == "insert":
        k = 1 + int(b * 64)
        return data[:i] + bytes((c * 31 + j * 7) % 256 for j in range(k)) + data[i:]
    raise ValueError(name)


def _h5_dataset_names(f) -> list[str]:
    names = []
    f.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) else None)
    return sorted(names)


_H5_DTYPES = ("float_nan", "string", "bool", "int64_huge", "complex", "compound", "float_frac", "negative")
_H5_SHAPES = ("2d", "scalar", "empty", "short", "huge")
_ATTR_VALUES = (-5, 0, 1 << 62, np.array([3, 4, 5]), "abc", np.nan, 2.5, np.array([], np.int64))


def _recast(data: np.ndarray, kind: str) -> np.ndarray:
    data = np.atleast_1d(data)
    if kind == "float_nan":
        out = data.astype(np.float64)
        out[len(out) // 2] = np.nan
        return out
    if kind == "string":
        return data.astype("S8")
    if kind == "bool":
        return data.astype(bool)
    if kind == "int64_huge":
        out = data.astype(np.int64)
        out[len(out) // 3] = 1 << 62
        return out
    if kind == "complex":
        return data.astype(np.complex128)
    if kind == "compound":
        out = np.zeros(len(data), [("a", np.int32), ("b", np.float32)])
        out["a"] = data.astype(np.int32).ravel()[: len(out)] if data.ndim == 1 else 0
        return out
    if kind == "float_frac":
        return data.astype(np.float64) + 0.5
    if kind == "negative":
        return -np.abs(data.astype(np.int64)) - 1
    raise ValueError(kind)


def apply_h5(path: pathlib.Path, op: tuple) -> None:
    """A structural HDF5 mutation: ("h5_drop" | "h5_dtype" | "h5_shape" | "h5_attr", a, b, c)."""
    name, a, b, c = op
    with h5py.File(path, "a") as f:
        names = _h5_dataset_names(f)
        target = names[int(a * len(names)) % len(names)] if names else None
        if name == "h5_attr":
            keys = ("width", "height", "sensor_resolution")
            f.attrs[keys[c % 3]] = _ATTR_VALUES[int(b * len(_ATTR_VALUES))]
            if target is not None and c % 4 == 3:
                f[target].attrs["time_unit"] = _ATTR_VALUES[int(b * len(_ATTR_VALUES))]
            return
        if target is None:
            return
        old = f[target]
        if old.size > (1 << 22):  # an earlier op declared it huge: reading it is the fuzzer's cost, not a case
            return
        data = old[()]
        attrs = dict(old.attrs)
        del f[target]
        if name == "h5_drop":
            return
        if name == "h5_dtype":
            new = f.create_dataset(target, data=_recast(np.asarray(data), _H5_DTYPES[int(b * len(_H5_DTYPES))]))
        elif name == "h5_shape":
            kind = _H5_SHAPES[int(b * len(_H5_SHAPES))]
            arr = np.asarray(data)
            if kind == "2d":
                new = f.create_dataset(target, data=np.stack([arr, arr]))
            elif kind == "scalar":
                new = f.create_dataset(target, data=arr.ravel()[0] if arr.size else 0)
            elif kind == "empty":
                new = f.create_dataset(target, data=arr[:0] if arr.ndim else np.empty(0))
            elif kind == "short":
                new = f.create_dataset(target, data=arr[: max(len(arr) - 1 - c % 5, 0)] if arr.ndim else arr)
            else:  # a huge declared length, its data never written (HDF5 stores nothing for it)
                shape = (HUGE[c % 3], *arr.shape[1:]) if arr.ndim else (HUGE[c % 3],)
                new = f.create_dataset(target, shape=shape, maxshape=(None, *shape[1:]),
                                       dtype=arr.dtype if arr.dtype.kind != "O" else np.int64,
                                       chunks=(1024, *shape[1:]))
                new[: min(len(arr), 1024) if arr.ndim else 1] = arr[:1024] if arr.ndim else arr
        else:
            raise ValueError(name)
        for k, v in attrs.items():
            new.attrs[k] = v


_NPZ_KINDS = ("drop", "float_nan", "string", "2d", "empty", "huge_header", "negative", "float_frac", "scalar")


def _npy_bytes(arr: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    np.lib.format.write_array(buf, arr, allow_pickle=False)
    return buf.getvalue()


def _npy_huge_header(shape, dtype, body: bytes) -> bytes:
    """An .npy member whose header declares `shape` but which holds only `body`."""
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)),
                                               "fortran_order": False, "shape": tuple(shape)})
    return buf.getvalue() + body


def apply_npz(path: pathlib.Path, op: tuple) -> None:
    """A structural npz mutation: one member replaced ("npz", a, b, c)."""
    import zipfile

    _, a, b, c = op
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist()}
        method = z.infolist()[0].compress_type
    names = sorted(members)
    target = names[int(a * len(names)) % len(names)]
    kind = _NPZ_KINDS[int(b * len(_NPZ_KINDS))]
    import io

    arr = np.lib.format.read_array(io.BytesIO(members[target]), allow_pickle=False)
    if kind == "drop":
        del members[target]
    elif kind == "huge_header":
        members[target] = _npy_huge_header((HUGE[c % 3],), arr.dtype, members[target][-64:])
    elif kind == "2d":
        members[target] = _npy_bytes(np.stack([np.atleast_1d(arr)] * 2))
    elif kind == "empty":
        members[target] = _npy_bytes(np.atleast_1d(arr)[:0])
    elif kind == "scalar":
        members[target] = _npy_bytes(np.asarray(np.atleast_1d(arr).ravel()[0] if arr.size else 0))
    else:
        members[target] = _npy_bytes(_recast(arr, kind))
    with zipfile.ZipFile(path, "w", compression=method) as z:
        for n, data in members.items():
            z.writestr(n, data)


_TEXT_LINES = (b"# sensor_size 0 0", b"# sensor_size 99999999999999999999 3", b"nan 1 2 1", b"1e400 1 2 1",
               b"0.1 1e300 2 1", b"0.1 -4 2 1", b"0.1 1 2 7", b"0.1 1 2", b"0.1 1 2 1 5", b"\x00\x00\x00",
               b"\xff\xfe 1 2 1", b"0.1,1,2,1", b"0.1 1.5 2 1", b"0.1 3000000000 2 1", b"inf 1 2 0",
               b"0x10 1 2 1", b"1_0 1 2 1", b"   ", b"0.1 1 2 1 # c", b"0.1\t1\t2\t1", b"-0.0 0 0 -1")


def apply_text(path: pathlib.Path, op: tuple) -> None:
    """A line-level text mutation: a crafted line inserted or replacing one ("text", a, b, c)."""
    _, a, b, c = op
    lines = path.read_bytes().split(b"\n")
    i = int(a * len(lines))
    line = _TEXT_LINES[int(b * len(_TEXT_LINES))]
    if c % 2:
        lines[min(i, len(lines) - 1)] = line
    else:
        lines.insert(i, line)
    path.write_bytes(b"\n".join(lines))


_NPY_KINDS = ("huge_header", "complex", "4d", "empty", "float_nan", "int32", "float_range", "bool", "string")


def apply_npy(path: pathlib.Path, op: tuple) -> None:
    """A structural .npy image mutation ("npy", a, b, c)."""
    _, a, b, c = op
    arr = np.load(path)
    kind = _NPY_KINDS[int(b * len(_NPY_KINDS))]
    if kind == "huge_header":
        path.write_bytes(_npy_huge_header((HUGE[c % 3], 1 + c % 4), arr.dtype, arr.tobytes()[:256]))
        return
    new = {"complex": lambda: arr.astype(np.complex64), "4d": lambda: arr[None, ..., None],
           "empty": lambda: arr[:0], "float_nan": lambda: np.where(arr > 0.5, np.nan, arr),
           "int32": lambda: (arr * 100).astype(np.int32), "float_range": lambda: arr * 3 - 1,
           "bool": lambda: arr > 0.5, "string": lambda: arr.astype("S4")}[kind]()
    np.save(path, new)


def apply_png(path: pathlib.Path, op: tuple) -> None:
    """A PNG header mutation with a valid CRC ("png", a, b, c): IHDR width/height set to a
    huge or zero value, or a bad bit depth / colour type, so the decoder gets past the CRC."""
    _, a, b, c = op
    data = bytearray(path.read_bytes())
    ihdr = bytearray(data[16:29])
    field = int(a * 4)
    if field < 2:
        struct.pack_into(">I", ihdr, 4 * field, [0, 1 << 31, 1 << 16, 100_000, 0x7FFFFFFF][c % 5])
    elif field == 2:
        ihdr[8] = [0, 3, 7, 32, 255][c % 5]
    else:
        ihdr[9] = [1, 5, 7, 255][c % 4]
    data[16:29] = ihdr
    data[29:33] = struct.pack(">I", zlib.crc32(b"IHDR" + bytes(ihdr)))
    path.write_bytes(bytes(data))


# Prophesee RAW / DAT: the `%` header's lines, and the words (RAW) or records (DAT) after it

#: Header lines put in place of, or before, one of the header's (each without its newline):
#: unknown, empty or other encodings; missing, zero, negative, huge or non-ASCII sizes; an
#: early `% end`; a line longer than the reader's line limit; more lines than its line limit.
_PROPHESEE_LINES = (
    b"% evt 9.9", b"% evt", b"% evt 2.0", b"% evt 2.1", b"% evt 3.0", b"% format EVT9", b"% format ",
    b"% format EVT2", b"% format EVT21;endianness=legacy", b"% format EVT3;height=0;width=64",
    b"% format EVT3;height=99999999999999999999;width=64", b"% format EVT2;height=-48;width=64",
    b"% format EVT21;height=48", b"% geometry 0x0", b"% geometry 99999999999x48", b"% geometry -64x48",
    b"% geometry 64x", b"% geometry 8x8", b"% geometry 65536x65536", b"% geometry 65537x1",
    b"% geometry \xb2x\xb3", b"% Width 0", b"% Height -1", b"% Width 99999999999", b"% Height 3",
    b"% Width \xb9", b"% end", b"%", b"%end", b"% " + b"x" * 70_000, b"\n".join([b"% c"] * 10_001),
)
#: Word bytes of each RAW encoding, by the names a `% evt` or `% format` line gives it.
_RAW_WORD_BYTES = {b"2.0": 4, b"2": 4, b"evt2": 4, b"evt2.0": 4, b"2.1": 8, b"evt21": 8, b"evt2.1": 8,
                   b"3.0": 2, b"3": 2, b"evt3": 2, b"evt3.0": 2}


def _prophesee_header(data: bytes) -> tuple[list[bytes], int]:
    """The `%` header lines of `data` (without newlines, `% end` included) and the offset of
    the first byte after them, read independently of the package's reader: lines starting
    with `%`, up to a `% end` or the first line that does not start with `%`."""
    lines, off = [], 0
    while data.startswith(b"%", off) and (end := data.find(b"\n", off)) >= 0:
        lines.append(data[off:end])
        off = end + 1
        if lines[-1][1:].strip().lower() == b"end":
            break
    return lines, off


def _raw_encoding(lines: list[bytes]) -> tuple[int, bool]:
    """(word bytes, legacy EVT 2.1 word order) of the encoding the header lines name (the last
    `% evt` / `% format` line that names a known one); a ValueError where none does."""
    found = None
    for line in lines:
        key, _, value = line[1:].strip().partition(b" ")
        if key.lower() == b"evt" and value.strip().lower() in _RAW_WORD_BYTES:
            found = (_RAW_WORD_BYTES[value.strip().lower()], False)
        elif key.lower() == b"format" and (name := value.split(b";")[0].strip().lower()) in _RAW_WORD_BYTES:
            found = (_RAW_WORD_BYTES[name], b"endianness=legacy" in value.lower())
    if found is None:
        raise ValueError("no known RAW encoding in the header")
    return found


def apply_header(path: pathlib.Path, op: tuple) -> None:
    """A Prophesee header mutation ("header", a, b, c): header line `a` replaced by, or preceded
    by, a line of `_PROPHESEE_LINES` (`b`), deleted, or the file cut inside it (no newline, no
    data after it): `c % 4` picks which."""
    _, a, b, c = op
    data = path.read_bytes()
    lines, off = _prophesee_header(data)
    if not lines:
        raise ValueError("no header")
    i = int(a * len(lines))
    line = _PROPHESEE_LINES[int(b * len(_PROPHESEE_LINES))]
    mode = c % 4
    if mode == 3:  # the header does not end: the file stops inside line i
        path.write_bytes(data[: sum(len(x) + 1 for x in lines[:i]) + len(lines[i])])
        return
    if mode == 0:
        lines[i] = line
    elif mode == 1:
        lines.insert(i, line)
    else:
        del lines[i]
    path.write_bytes(b"".join(x + b"\n" for x in lines) + data[off:])


_RAW_KINDS = ("unknown_type", "time_back", "huge_xy", "trigger")


def _raw_words(size: int, kind: str, c: int) -> list[int]:
    """1-3 words of `size` bytes (4: EVT 2.0, 8: EVT 2.1, 2: EVT 3.0), by the published bit
    layouts (see `tests/helpers/prophesee.py`) with values the seeds never hold."""
    k = 1 + c % 3
    ch = c % (16 if size == 2 else 32) if c % 3 == 0 else 0  # trigger edges: mostly on the seeds' channel 0

    def edge(j):  # alternating edges, all at one time: a zero-length exposure, or unpaired edges
        return (c // 3 + j) % 2

    if size == 2:  # EVT 3.0: type in bits 15..12
        if kind == "unknown_type":
            return [([0x1, 0x7, 0x9, 0xB, 0xC, 0xD, 0xE, 0xF][(c + j) % 8] << 12) | (c * 37 + j) % 4096
                    for j in range(k)]
        if kind == "time_back":  # time high backwards (2048+: taken as a wrap), or time low backwards
            value = [0, 1, 2048 + c % 100, 0xFFF][c % 4]
            return [((0x8 if c % 5 else 0x6) << 12) | value] * k
        if kind == "huge_xy":  # y / x / a vector base at the 11-bit limit, then 12 or more vectors past it
            y, x = 2047 - c % 7, 2047 - c % 11
            return [y, (0x2 << 12) | (c % 2) << 11 | x, (0x3 << 12) | x] + [(0x4 << 12) | 0xFFF] * (1 + c % 12)
        return [(0xA << 12) | ch << 8 | edge(j) for j in range(k)]
    top = 8 * size - 4  # EVT 2.x: type in the top nibble, time low in the next 6 bits
    if kind == "unknown_type":
        return [([0x2, 0x3, 0x4, 0x5, 0x6, 0x7, 0x9, 0xB, 0xC, 0xD, 0xE, 0xF][(c + j) % 12] << top)
                | ((c * 2654435761 + j) % (1 << top)) for j in range(k)]
    if kind == "time_back":  # a drop of 2^27 or more is taken as a wrap
        value = [0, 1, (1 << 27) + c, 0x0FFFFFFF][c % 4]
        return [(0x8 << top) | (value << (top - 28))] * k
    if kind == "huge_xy":
        x, y = 2047 - c % 11, 2047 - c % 7
        if size == 4:
            return [((c % 2) << 28) | (c % 64) << 22 | x << 11 | y] * k
        return [((c % 2) << 60) | (c % 64) << 54 | x << 43 | y << 32 | (0xFFFFFFFF >> (c % 32))] * k
    if size == 4:
        return [(0xA << 28) | (c % 64) << 22 | ch << 8 | edge(j) for j in range(k)]
    return [(0xA << 60) | (c % 64) << 54 | ch << 40 | edge(j) << 32 for j in range(k)]


def apply_raw_word(path: pathlib.Path, op: tuple) -> None:
    """A RAW word mutation ("raw_word", a, b, c): 1-3 words of an unknown type, a time high
    (or EVT 3.0 time low) going backwards, coordinates past the geometry (and the 11-bit
    limit, through EVT 2.1 masks and EVT 3.0 vectors) or trigger edges (`b` picks the kind, then
    in the lower or upper half of the kind's share of [0, 1) writes over or inserts them) at
    word `a`, in the encoding the header names."""
    _, a, b, c = op
    data = path.read_bytes()
    lines, off = _prophesee_header(data)
    size, legacy = _raw_encoding(lines)
    words = _raw_words(size, _RAW_KINDS[int(b * len(_RAW_KINDS))], c)
    if legacy:
        words = [(w << 32 | w >> 32) & (1 << 64) - 1 for w in words]
    new = b"".join(w.to_bytes(size, "little") for w in words)
    n = (len(data) - off) // size
    at = off + size * int(a * n)
    end = at + (len(new) if int(b * 2 * len(_RAW_KINDS)) % 2 == 0 else 0)
    path.write_bytes(data[:at] + new + data[min(end, len(data)):])


def apply_raw_truncate(path: pathlib.Path, op: tuple) -> None:
    """The RAW data cut inside a word ("raw_truncate", a, b, c): after word `a`, `1 + c %
    (word bytes - 1)` bytes of the next one kept."""
    _, a, b, c = op
    data = path.read_bytes()
    lines, off = _prophesee_header(data)
    size, _ = _raw_encoding(lines)
    n = (len(data) - off) // size
    path.write_bytes(data[: off + size * int(a * n) + 1 + c % (size - 1)])


def apply_dat_type(path: pathlib.Path, op: tuple) -> None:
    """DAT event type or event size byte changed ("dat_type", a, b, c): `b` < 0.5 the type
    (an unknown one, or none), else the size (anything but the 8 of CD events)."""
    _, a, b, c = op
    data = bytearray(path.read_bytes())
    _, off = _prophesee_header(bytes(data))
    if off + 2 > len(data):
        raise ValueError("no type and size bytes")
    if b < 0.5:
        data[off] = (0x00, 0x01, 0x0C, 0x10, 0xFF)[c % 5]
    else:
        data[off + 1] = (0, 1, 4, 7, 9, 16, 255)[c % 7]
    path.write_bytes(bytes(data))


_DAT_KINDS = ("huge_x", "huge_y", "polarity", "time_back", "time_huge")


def apply_dat_record(path: pathlib.Path, op: tuple) -> None:
    """A DAT record changed ("dat_record", a, b, c): record `a` given x or y past the geometry
    (up to the 14-bit limit), a polarity nibble of 2-15, a time of 0 (backwards) or 2^32 - 1."""
    _, a, b, c = op
    data = bytearray(path.read_bytes())
    _, off = _prophesee_header(bytes(data))
    off += 2
    n = (len(data) - off) // 8
    if n == 0:
        raise ValueError("no records")
    at = off + 8 * int(a * n)
    t, d = struct.unpack_from("<II", data, at)
    kind = _DAT_KINDS[int(b * len(_DAT_KINDS))]
    if kind == "huge_x":
        d = (d & ~0x3FFF) | (0x3FFF - c % 16)
    elif kind == "huge_y":
        d = (d & ~(0x3FFF << 14)) | (0x3FFF - c % 16) << 14
    elif kind == "polarity":
        d = (d & 0x0FFFFFFF) | (2 + c % 14) << 28
    elif kind == "time_back":
        t = 0
    else:
        t = 0xFFFFFFFF
    struct.pack_into("<II", data, at, t, d & 0xFFFFFFFF)
    path.write_bytes(bytes(data))


_STRUCT_APPLY = {"text": apply_text, "npz": apply_npz, "npy": apply_npy, "png": apply_png, "header": apply_header,
                 "raw_word": apply_raw_word, "raw_truncate": apply_raw_truncate, "dat_type": apply_dat_type,
                 "dat_record": apply_dat_record}

#: Structural mutation kinds per seed format.
STRUCT_OPS = {
    "txt": ("text",), "csv": ("text",), "npz": ("npz",), "npz_compressed": ("npz",),
    "h5_dsec": ("h5_drop", "h5_dtype", "h5_shape", "h5_attr"),
    "h5_flat": ("h5_drop", "h5_dtype", "h5_shape", "h5_attr"),
    "h5_recording": ("h5_drop", "h5_dtype", "h5_shape", "h5_attr"),
    "png": ("png",), "npy": ("npy",), "aedat4": (),
    **{fmt: ("header", "raw_word", "raw_truncate") for fmt in PROPHESEE if fmt != "dat"},
    "dat": ("header", "dat_type", "dat_record"),
}


def mutate(path: pathlib.Path, ops: list[tuple]) -> None:
    """Apply `ops` in turn to the file at `path` (in place). A structural op on a file that
    earlier byte ops have made unreadable by its library is skipped."""
    for op in ops:
        name = op[0]
        if name in BYTE_OPS:
            path.write_bytes(apply_bytes(path.read_bytes(), op))
            continue
        try:
            _STRUCT_APPLY.get(name, apply_h5)(path, op)
        except Exception:  # noqa: BLE001 -- the seed is already broken for this library
            pass


# ------------------------------------------------------------------------------------------
# Reading a case

#: Bound on the Python-visible memory a read may allocate: a constant plus a multiple of the
#: file's size (a reader holds a few copies of what the file stores, never what it declares).
MEMORY_BASE = 64 << 20
MEMORY_PER_BYTE = 64


def _valid_events(ev) -> bool:
    if not isinstance(ev, Events):
        return False
    n = len(ev)
    w, h = ev.sensor_size
    return (
        all(a.shape == (n,) for a in (ev.x, ev.y, ev.t, ev.p)) and w > 0 and h > 0
        and (n == 0 or (0 <= ev.x.min() and ev.x.max() < w and 0 <= ev.y.min() and ev.y.max() < h))
        and bool(np.all(np.isfinite(ev.t))) and bool(np.all(np.abs(ev.p) == 1))
        and (n < 2 or bool(np.all(ev.t[1:] >= ev.t[:-1])))
    )


def _valid_image(img) -> bool:
    return (isinstance(img, np.ndarray) and img.dtype == np.float32 and img.size > 0
            and (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3))
            and bool(np.all(np.isfinite(img))) and float(img.min()) >= 0.0 and float(img.max()) <= 1.0)


def read_case(kind: str, path: pathlib.Path) -> bool:
    """Read `path` as the seed `kind` does; True if the result is valid. Raises what it raises."""
    if kind in ("png", "npy"):
        img, _ = read_image(path)
        return _valid_image(img)
    if kind in ("h5_recording", "aedat4"):
        ok = True
        if kind == "aedat4":
            ok = _valid_events(read_events(path))
        with open_recording(path) as rec:
            for fr in rec.iter_frames(margin=0.001):
                ok = ok and _valid_image(fr.image) and _valid_events(fr.events) and fr.t_end > fr.t_begin
            ok = ok and _valid_events(rec.events_between(rec.exposures[0, 0], rec.exposures[-1, 1]))
        return ok
    if kind in PROPHESEE:
        return _read_prophesee(kind, path)
    ok = _valid_events(read_events(path))
    if kind.startswith("h5"):  # the binary-search path too
        ok = ok and _valid_events(read_events(path, t_range=(0.01, 0.03))) if _has_events_in(path) else ok
    return ok


def _has_events_in(path) -> bool:
    ev = read_events(path)
    return bool(np.any((ev.t >= 0.01) & (ev.t < 0.03)))


#: Most frame files a trigger case gets: a mutated file with more exposures than this gets a
#: folder of too few frames (an InputError from the pairing, after the scan of the file).
MAX_TRIGGER_FRAMES = 8


def _frames_dir(d: pathlib.Path, n: int) -> pathlib.Path:
    """A folder under `d` of `n` grey PNG frames of the Prophesee seeds' size (made once)."""
    folder = d / "frames" / str(n)
    if not folder.is_dir():
        folder.mkdir(parents=True)
        w, h = PROPHESEE_SIZE
        for k in range(n):
            write_image(folder / f"f{k}.png", np.full((h, w), 0.1 * (k + 1), np.float32))
    return folder


def _valid_triggers(t, channel, edge) -> bool:
    n = t.shape[0] if t.ndim == 1 else -1
    return (t.dtype == np.float64 and channel.shape == edge.shape == (n,) and bool(np.all(np.isfinite(t)))
            and bool(np.all((channel >= 0) & (channel < 32))) and bool(np.all((edge == 0) | (edge == 1))))


#: Prophesee decoding block sizes for the fuzz cases: chunks of 4 KiB (a seed is 4-8 of them)
#: and bisection blocks of 64 words, so the decoder state crosses chunk boundaries, slices
#: resume from checkpoints and the bisection reads several blocks, as in a large file.
PROPHESEE_CHUNK_BYTES, PROPHESEE_SEEK_BLOCK = 4096, 64


@contextlib.contextmanager
def _small_blocks():
    """`jaxdeblur._prophesee`'s `CHUNK_BYTES` and `SEEK_BLOCK` set to the fuzz sizes, then restored."""
    saved = _prophesee.CHUNK_BYTES, _prophesee.SEEK_BLOCK
    _prophesee.CHUNK_BYTES, _prophesee.SEEK_BLOCK = PROPHESEE_CHUNK_BYTES, PROPHESEE_SEEK_BLOCK
    try:
        yield
    finally:
        _prophesee.CHUNK_BYTES, _prophesee.SEEK_BLOCK = saved


def _read_prophesee(kind: str, path: pathlib.Path) -> bool:
    """A Prophesee file read as the package offers it (in `_small_blocks`): `read_events` whole
    and sliced (EVT 2.x bisects for the slice), `iter_events` (the same events, chunk by chunk)
    and, for RAW, the trigger edges and the trigger-paired recording `deblur --frames
    --trigger-channel` opens (a full scan, then each frame's slice resumed from a checkpoint).

    Where the file's events come in time order (no `UnsortedEventsWarning`), the slice and
    each frame's events must be exactly the whole read's events in their time range."""
    with _small_blocks():
        return _read_prophesee_blocks(kind, path)


def _read_prophesee_blocks(kind: str, path: pathlib.Path) -> bool:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UnsortedEventsWarning)
        ev = read_events(path)
    in_order = not any(issubclass(w.category, UnsortedEventsWarning) for w in caught)
    ok = _valid_events(ev)

    def matches(part: Events, t0: float, t1: float) -> bool:
        """`part` valid, in `[t0, t1)`, and (file in time order) all of the whole read's events
        there. Not necessarily the whole read's sensor size: where a header states no geometry,
        the size is inferred from the events read (docs/contract.md, formats), so a slice
        without the file's outermost events infers a smaller one."""
        return (_valid_events(part) and bool(np.all((part.t >= t0) & (part.t < t1)))
                and (not in_order or events_equal(part, ev.time_slice(t0, t1), sensor_size=False)))

    if np.any((ev.t >= 0.01) & (ev.t < 0.03)):
        ok = ok and matches(read_events(path, t_range=(0.01, 0.03)), 0.01, 0.03)
    chunks = list(iter_events(path, sensor_size=ev.sensor_size))
    ok = ok and all(_valid_events(c) for c in chunks) and sum(len(c) for c in chunks) == len(ev)
    if kind == "dat":
        return ok
    t, channel, edge = read_triggers(path)
    ok = ok and _valid_triggers(t, channel, edge)
    pairs = int(np.sum(channel == TRIGGER_CHANNEL)) // 2
    frames = _frames_dir(path.parent, min(max(pairs, 1), MAX_TRIGGER_FRAMES))
    margin = 0.001
    with open_trigger_recording(path, frames, TRIGGER_CHANNEL) as rec:
        for fr in rec.iter_frames(margin=margin):
            ok = (ok and _valid_image(fr.image) and fr.t_end > fr.t_begin
                  and matches(fr.events, fr.t_begin - margin, fr.t_end + margin))
    return ok


def run_case(kind: str, path: pathlib.Path) -> tuple[str, str, float, int]:
    """(outcome, detail, seconds, peak bytes traced) of reading one mutated file."""
    size = path.stat().st_size
    tracemalloc.start()
    start = time.perf_counter()
    try:
        ok = read_case(kind, path)
        outcome, detail = ("read", "") if ok else ("other", "returned an invalid result")
    except InputError as err:
        text = str(err)
        outcome, detail = ("InputError", text) if "\n" not in text and text else ("other", f"multi-line: {text!r}")
    except Exception as err:  # noqa: BLE001 -- what the fuzzer looks for
        outcome, detail = "other", f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"
    seconds = time.perf_counter() - start
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    if peak > MEMORY_BASE + MEMORY_PER_BYTE * size:
        outcome, detail = "other", f"allocated {peak} bytes for a {size}-byte file"
    return outcome, detail, seconds, peak
