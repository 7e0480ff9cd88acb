"""Mutated files for the reader fuzz tests (`tests/test_fuzz.py`) and benchmark
(`benchmarks/fuzz_readers.py`).

A case is a seed format (a small valid file written here) and a list of mutations: byte-level
(`truncate`, `flip`, `fill`, `insert`) on any file, or structural, applied through the format's
own library (an HDF5 dataset dropped, recast, reshaped or declared huge; an npz member replaced;
a text line or header changed; an `.npy` header declaring another shape). `run_case` reads the
result with the package's public reader and classifies it: "read" (and the result is valid),
"InputError" (one line), or "other" (any other exception, a result that is not valid, or more
memory than the bound) -- the last is a reader bug.
"""

import pathlib
import struct
import time
import tracemalloc
import zlib

import h5py
import numpy as np

from jaxdeblur import Events, InputError, read_events, read_image, write_events, write_image, write_recording
from jaxdeblur import open_recording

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
    else:
        raise ValueError(fmt)
    return path


#: Seed formats made here (AEDAT4 has no writer: the benchmark seeds it from real files).
FORMATS = ("txt", "csv", "npz", "npz_compressed", "h5_dsec", "h5_flat", "h5_recording", "png", "npy")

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


#: Structural mutation kinds per seed format.
STRUCT_OPS = {
    "txt": ("text",), "csv": ("text",), "npz": ("npz",), "npz_compressed": ("npz",),
    "h5_dsec": ("h5_drop", "h5_dtype", "h5_shape", "h5_attr"),
    "h5_flat": ("h5_drop", "h5_dtype", "h5_shape", "h5_attr"),
    "h5_recording": ("h5_drop", "h5_dtype", "h5_shape", "h5_attr"),
    "png": ("png",), "npy": ("npy",), "aedat4": (),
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
            {"text": apply_text, "npz": apply_npz, "npy": apply_npy, "png": apply_png}.get(
                name, apply_h5)(path, op)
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
    ok = _valid_events(read_events(path))
    if kind.startswith("h5"):  # the binary-search path too
        ok = ok and _valid_events(read_events(path, t_range=(0.01, 0.03))) if _has_events_in(path) else ok
    return ok


def _has_events_in(path) -> bool:
    ev = read_events(path)
    return bool(np.any((ev.t >= 0.01) & (ev.t < 0.03)))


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
