"""Prophesee event files: RAW (EVT 2.0, EVT 2.1, EVT 3.0) and DAT, decoded with vectorised numpy.

Formats (Prophesee's published encoding specifications; all little-endian):

- Header: ASCII lines starting with `%`, ending at `% end` (or at the first line that does not
  start with `% `). RAW: the encoding from `% evt 2.0|2.1|3.0` or `% format EVT2|EVT21|EVT3;...`
  (`endianness=legacy` on EVT21: the two 32-bit halves of each word swapped); the sensor size
  from `% geometry WxH` or the `width=`/`height=` keys of `% format`. DAT: `% Width`, `% Height`
  (or `% geometry`), then two bytes: event type, event size (8).
- EVT 2.0: 32-bit words, type in bits 31..28: CD_OFF 0x0 / CD_ON 0x1 (`[27:22]` time low 6 bits,
  `[21:11]` x, `[10:0]` y), EVT_TIME_HIGH 0x8 (`[27:0]` time bits 33..6), EXT_TRIGGER 0xA
  (`[27:22]` time low, `[12:8]` channel, `[0]` edge).
- EVT 2.1: 64-bit words, type in bits 63..60: EVT_NEG 0x0 / EVT_POS 0x1 (`[59:54]` time low,
  `[53:43]` x of the group's first pixel, `[42:32]` y, `[31:0]` valid mask: bit i is an event at
  x + i), EVT_TIME_HIGH 0x8 (`[59:32]`), EXT_TRIGGER 0xA (`[59:54]` time low, `[44:40]` channel,
  `[32]` edge).
- EVT 3.0: 16-bit words, type in bits 15..12, decoded against state registers: EVT_ADDR_Y 0x0
  (`[10:0]` y), EVT_ADDR_X 0x2 (one event: `[11]` polarity, `[10:0]` x), VECT_BASE_X 0x3
  (`[11]` polarity, `[10:0]` base x), VECT_12 0x4 / VECT_8 0x5 (valid mask of 12 / 8 pixels
  from base x, which then advances by 12 / 8), EVT_TIME_LOW 0x6 and EVT_TIME_HIGH 0x8 (the
  low and high 12 bits of a 24-bit us time), EXT_TRIGGER 0xA (`[11:8]` channel, `[0]` edge).
- DAT: 8-byte records, uint32 time (us) and uint32 `[13:0]` x, `[27:14]` y, `[31:28]` polarity.

Time-high counters that wrap (EVT 3.0 every 2^24 us, EVT 2.x every 2^34 us) are unwrapped:
a time-high at least half the counter's range below the previous one counts one wrap. Times are us from the camera's
origin; the readers return them as float64 s.

Decoding: no per-event Python loop. Each chunk of words is decoded at once; a state register
(y, time high, time low, base x, polarity) is forward-filled to every word by
`np.maximum.accumulate` of the index of its last writer, with the previous chunk's final
state where no writer precedes; vector masks expand through a `[words, bits]` bit matrix.
Events whose state is not yet known (before the first time high, y or base x) are dropped.

Bounded memory: a RAW file is read `CHUNK_BYTES` at a time; `PropheseeFile` records a
checkpoint (byte offset, decoder state, largest event time so far) per chunk, so a time slice
resumes from the last checkpoint before it and stops once the time-high base passes its end.
EVT 2.x words stand alone but for the time high, so a first slice bisects the memory-mapped
words for its TIME_HIGH word; EVT 3.0 (whose 24-bit counter wraps every 16.8 s and whose y,
base x and time low are state) scans forward from the last checkpoint.
DAT records have a fixed size: a slice is found by bisection on the memory-mapped times.
"""

import bisect
import pathlib
import re
from collections.abc import Iterator
from typing import NamedTuple

import numpy as np

from ._errors import InputError
from ._events import Events
from ._files import (
    PER_SECOND,
    PathLike,
    RawEvents,
    check_readable,
    choose_time_unit,
    clip_to_range,
    format_of,
    h5_first_at_least,
    to_seconds,
    wrap_errors,
)

#: Bytes of words decoded at once (a multiple of 8): bounds the temporaries of one chunk.
CHUNK_BYTES = 1 << 20
#: Words read at a time while looking for a TIME_HIGH word (EVT 2.x slice bisection).
SEEK_BLOCK = 4096
#: RAW encodings, by the name `Header.encoding` carries.
ENCODINGS = ("evt2", "evt21", "evt3")
_HEADER_LINES = 10_000  # a longer run of '%' lines is not a header
_EVT_NAMES = {"2.0": "evt2", "2": "evt2", "2.1": "evt21", "3.0": "evt3", "3": "evt3",
              "evt2": "evt2", "evt21": "evt21", "evt3": "evt3", "evt2.0": "evt2", "evt2.1": "evt21",
              "evt3.0": "evt3"}


class Header(NamedTuple):
    """What a Prophesee file's ASCII header says.

    Attributes:
        encoding: "evt2", "evt21", "evt3" (RAW) or "dat".
        sensor_size: `(width, height)` px, or None where the header does not give it.
        data_offset: byte offset of the first binary word (DAT: of the first record).
        legacy: EVT 2.1 with the 32-bit halves of each word swapped.
        lines: the header lines, decoded as Latin-1, without the leading `%`.
    """

    encoding: str
    sensor_size: tuple[int, int] | None
    data_offset: int
    legacy: bool
    lines: tuple[str, ...]


class Decoded(NamedTuple):
    """One chunk's events and trigger edges, times in us (int64)."""

    x: np.ndarray  # [n] int32 px
    y: np.ndarray  # [n] int32 px
    t: np.ndarray  # [n] int64 us
    p: np.ndarray  # [n] uint8 0/1
    trig_t: np.ndarray  # [m] int64 us
    trig_channel: np.ndarray  # [m] int16
    trig_value: np.ndarray  # [m] uint8 0 (falling) / 1 (rising)


def read_header(path: pathlib.Path, dat: bool) -> Header:
    """Parse the `%` header of a RAW (`dat=False`) or DAT file; an `InputError` naming `path`
    when the encoding is missing, unknown or the header does not end."""
    lines, offset = [], 0
    with open(path, "rb") as f:
        for _ in range(_HEADER_LINES):
            line = f.readline(1 << 16)
            if not line.startswith(b"%"):
                break
            if not line.endswith(b"\n"):
                raise InputError(f"{path}: the header does not end (truncated or not a Prophesee file?)")
            offset += len(line)
            text = line[1:].decode("latin-1").strip()
            if text.lower() == "end":
                break
            lines.append(text)
        else:
            raise InputError(f"{path}: more than {_HEADER_LINES} header lines (not a Prophesee file?)")
    size = None
    encoding, legacy, width, height = ("dat" if dat else None), False, None, None
    for text in lines:
        key, _, value = text.partition(" ")
        key, value = key.lower(), value.strip()
        if key == "geometry" and (m := re.fullmatch(r"(\d+)\s*[xX]\s*(\d+)", value)):
            size = (int(m[1]), int(m[2]))
        elif key == "width" and value.isdecimal():
            width = int(value)
        elif key == "height" and value.isdecimal():
            height = int(value)
        elif key == "evt" and not dat:
            encoding = _EVT_NAMES.get(value.lower(), encoding)
            if value.lower() not in _EVT_NAMES:
                raise InputError(f"{path}: unknown RAW encoding '% evt {value}' (known: 2.0, 2.1, 3.0)")
        elif key == "format" and not dat:
            name, *fields = value.split(";")
            if name.lower() not in _EVT_NAMES:
                raise InputError(f"{path}: unknown RAW encoding '% format {name}' (known: EVT2, EVT21, EVT3)")
            encoding = _EVT_NAMES[name.lower()]
            opts = dict(f.split("=", 1) for f in fields if "=" in f)
            legacy = opts.get("endianness", "").lower() == "legacy"
            if opts.get("width", "").isdecimal() and opts.get("height", "").isdecimal():
                size = (int(opts["width"]), int(opts["height"]))
    if size is None and width is not None and height is not None:
        size = (width, height)
    if encoding is None:
        raise InputError(f"{path}: the RAW header names no encoding (no '% evt ...' or '% format ...' line)")
    if size is not None and not (0 < size[0] <= 65536 and 0 < size[1] <= 65536):
        raise InputError(f"{path}: the header's sensor size {size[0]}x{size[1]} is not positive and at most 65536")
    return Header(encoding, size, offset, legacy, tuple(lines))


# ------------------------------------------------------------------------------------------
# Vectorised chunk decoders. State: a dict of int registers, -1 where not yet known.


def _fill(mask: np.ndarray, values: np.ndarray, prior: int) -> np.ndarray:
    """Each word's value of the register written by the words in `mask` (values `[mask.sum()]`):
    the last write at or before it, else `prior` (-1: unknown)."""
    idx = np.where(mask, np.arange(mask.shape[0]), -1)
    np.maximum.accumulate(idx, out=idx)
    full = np.full(mask.shape[0] + 1, prior, np.int64)  # slot 0 holds `prior`
    full[1:][mask] = values
    return full[idx + 1 if idx.size else idx]


def _unwrap_high(mask: np.ndarray, raw: np.ndarray, state: dict, period: int) -> np.ndarray:
    """Time-high values `[mask.sum()]` unwrapped (a drop by half of `period` or more counts one wrap),
    forward-filled to every word; updates `state["th_raw"]`, `state["wraps"]`, `state["th"]`."""
    raw = raw.astype(np.int64)
    if raw.size:
        prev = np.empty_like(raw)
        prev[0] = state["th_raw"] if state["th_raw"] >= 0 else raw[0]
        prev[1:] = raw[:-1]
        # a wrap is a drop of at least half the counter's range; a smaller step back is
        # taken as it is (as OpenEB's decoders do)
        wraps = state["wraps"] + np.cumsum(prev - raw >= period // 2)
        full = raw + wraps * period
        state["th_raw"], state["wraps"] = int(raw[-1]), int(wraps[-1])
    else:
        full = raw
    th = _fill(mask, full, state["th"])
    if raw.size:
        state["th"] = int(full[-1])
    return th


def _bits(masks: np.ndarray, n_bits: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows and bit positions of the set bits of `masks` `[m]` (at most `n_bits` <= 32 bits),
    in word then bit order: `np.unpackbits` of the little-endian bytes, a `[m, 8 * bytes]` matrix."""
    dtype = np.dtype("<u4" if n_bits > 16 else "<u2")
    as_bytes = np.ascontiguousarray(masks.astype(dtype)).view(np.uint8).reshape(-1, dtype.itemsize)
    width = 8 * dtype.itemsize
    flat = np.flatnonzero(np.unpackbits(as_bytes, axis=1, bitorder="little").view(np.bool_).ravel())
    return flat // width, flat % width  # 1-D flatnonzero of a bool view: ~10x a 2-D nonzero


def _decode_evt2(w: np.ndarray, state: dict) -> Decoded:
    typ = w >> np.uint32(28)
    is_th = typ == 8
    th = _unwrap_high(is_th, w[is_th] & np.uint32(0x0FFFFFFF), state, 1 << 28)
    t = (th << 6) | ((w >> np.uint32(22)) & np.uint32(0x3F)).astype(np.int64)
    cd = (typ <= 1) & (th >= 0)
    wc = w[cd]
    tr = (typ == 0xA) & (th >= 0)
    return Decoded(
        ((wc >> np.uint32(11)) & np.uint32(0x7FF)).astype(np.int32),
        (wc & np.uint32(0x7FF)).astype(np.int32),
        t[cd],
        typ[cd].astype(np.uint8),
        t[tr],
        ((w[tr] >> np.uint32(8)) & np.uint32(0x1F)).astype(np.int16),
        (w[tr] & np.uint32(1)).astype(np.uint8),
    )


def _decode_evt21(w: np.ndarray, state: dict) -> Decoded:
    typ = w >> np.uint64(60)
    is_th = typ == 8
    th = _unwrap_high(is_th, (w[is_th] >> np.uint64(32)) & np.uint64(0x0FFFFFFF), state, 1 << 28)
    t = (th << 6) | ((w >> np.uint64(54)) & np.uint64(0x3F)).astype(np.int64)
    cd = (typ <= 1) & (th >= 0)
    wc = w[cd]
    rows, bit = _bits(wc & np.uint64(0xFFFFFFFF), 32)
    x = ((wc >> np.uint64(43)) & np.uint64(0x7FF)).astype(np.int32)
    y = ((wc >> np.uint64(32)) & np.uint64(0x7FF)).astype(np.int32)
    tr = (typ == 0xA) & (th >= 0)
    return Decoded(
        x[rows] + bit.astype(np.int32),
        y[rows],
        t[cd][rows],
        typ[cd].astype(np.uint8)[rows],
        t[tr],
        ((w[tr] >> np.uint64(40)) & np.uint64(0x1F)).astype(np.int16),
        ((w[tr] >> np.uint64(32)) & np.uint64(1)).astype(np.uint8),
    )


def _decode_evt3(w: np.ndarray, state: dict) -> Decoded:
    # Registers are read only at the words that use them (events, triggers): the index of a
    # register's last writer at or before such a word is the running count of its writers.
    typ = (w >> np.uint16(12)).astype(np.uint8)
    low = (w & np.uint16(0xFFF)).astype(np.int32)
    single, v12, v8 = typ == 2, typ == 4, typ == 5
    pos = np.flatnonzero(single | v12 | v8 | (typ == 0xA))  # words that read the registers

    def register(writers: np.ndarray, values: np.ndarray, name: str) -> np.ndarray:
        """The register at each of `pos` (`values`: one per writer, in order); updates `state`."""
        k = np.cumsum(writers, dtype=np.int32)[pos] - 1
        if values.size:
            out = np.where(k >= 0, values[np.maximum(k, 0)], state[name])
            state[name] = int(values[-1])
            return out
        return np.full(pos.size, state[name], np.int64)

    is_th = typ == 8
    high = low[is_th].astype(np.int64)
    if high.size:  # unwrap: a drop of half the 12-bit range or more is one wrap of 2^24 us
        prev = np.empty_like(high)
        prev[0] = state["th_raw"] if state["th_raw"] >= 0 else high[0]
        prev[1:] = high[:-1]
        wraps = state["wraps"] + np.cumsum(prev - high >= 2048)
        state["th_raw"], state["wraps"] = int(high[-1]), int(wraps[-1])
        high = high + (wraps << 12)
    th = register(is_th, high, "th")
    is_tl = typ == 6
    tl = register(is_tl, low[is_tl], "tl")
    is_y = typ == 0
    y = register(is_y, low[is_y] & 0x7FF, "y")
    is_b = typ == 3
    pol = register(is_b, low[is_b] >> 11, "pol")
    # base x: the last VECT_BASE_X, advanced by 12 / 8 for each VECT_12 / VECT_8 since
    inc = v12.astype(np.int32) * 12 + v8.astype(np.int32) * 8
    c_in = np.cumsum(inc, dtype=np.int64)  # advances up to and including each word
    b_pos = np.flatnonzero(is_b)
    kb = np.cumsum(is_b, dtype=np.int32)[pos] - 1
    c_ex = c_in[pos] - inc[pos]
    if b_pos.size:
        b_val = (low[b_pos] & 0x7FF).astype(np.int64)
        base = np.where(kb >= 0, b_val[np.maximum(kb, 0)] - c_in[b_pos][np.maximum(kb, 0)], state["base"]) + c_ex
        base_known = (kb >= 0) | (state["base"] >= 0)
        state["base"] = int(b_val[-1] + c_in[-1] - c_in[b_pos[-1]])
    else:
        base = state["base"] + c_ex
        base_known = np.full(pos.size, state["base"] >= 0)
        if state["base"] >= 0 and w.size:
            state["base"] = int(state["base"] + c_in[-1])
    t_known = (th >= 0) & (tl >= 0)
    t = (th << 12) | np.maximum(tl, 0)
    tp, lp = typ[pos], low[pos]
    is_single = tp == 2
    ev = (is_single | (tp == 4) | (tp == 5)) & t_known & (y >= 0) & (is_single | (base_known & (pol >= 0)))
    masks = np.where(is_single, 1, np.where(tp == 5, lp & 0xFF, lp))[ev]
    starts = np.where(is_single, lp & 0x7FF, base)[ev]
    pols = np.where(is_single, lp >> 11, pol)[ev]
    rows, bit = _bits(masks, 12)
    tr = (tp == 0xA) & t_known
    return Decoded(
        (starts[rows] + bit).astype(np.int32),
        y[ev][rows].astype(np.int32),
        t[ev][rows],
        pols[rows].astype(np.uint8),
        t[tr],
        ((lp[tr] >> 8) & 0xF).astype(np.int16),
        (lp[tr] & 1).astype(np.uint8),
    )


_DECODERS = {"evt2": (_decode_evt2, np.dtype("<u4")), "evt21": (_decode_evt21, np.dtype("<u8")),
             "evt3": (_decode_evt3, np.dtype("<u2"))}
_TIME_HIGH_SHIFT = {"evt2": 6, "evt21": 6, "evt3": 12}


def new_state() -> dict:
    """A decoder's registers before the first word: all unknown."""
    return {"th_raw": -1, "wraps": 0, "th": -1, "tl": -1, "y": -1, "base": -1, "pol": -1}


def _empty() -> Decoded:
    i32, i64 = np.empty(0, np.int32), np.empty(0, np.int64)
    return Decoded(i32, i32, i64, np.empty(0, np.uint8), i64, np.empty(0, np.int16), np.empty(0, np.uint8))


def concat(parts: list[Decoded]) -> Decoded:
    """The chunks `parts` as one."""
    if not parts:
        return _empty()
    if len(parts) == 1:
        return parts[0]
    return Decoded(*(np.concatenate([p[k] for p in parts]) for k in range(7)))


# ------------------------------------------------------------------------------------------
# Files


class Checkpoint(NamedTuple):
    """Where decoding can resume: the byte offset of a chunk, the decoder state before it, and
    the largest event time (us) of everything before it (-1: none)."""

    offset: int
    state: dict
    t_max_before: int


class PropheseeFile:
    """A Prophesee RAW or DAT file, decoded on demand in bounded memory.

    Attributes:
        path: the file.
        header: its `Header` (encoding, sensor size).
        checkpoints: RAW only, `Checkpoint`s of the chunks scanned so far, in file order.
    """

    def __init__(self, path: pathlib.Path, dat: bool):
        self.path = path
        self.header = read_header(path, dat)
        self._size = path.stat().st_size
        if dat:
            self._open_dat()
        else:
            decode, dtype = _DECODERS[self.header.encoding]
            self._decode, self._dtype = decode, dtype
            n_bytes = self._size - self.header.data_offset
            if n_bytes % dtype.itemsize:
                raise InputError(
                    f"{path}: {n_bytes} data bytes are not a whole number of {dtype.itemsize}-byte "
                    f"{self.header.encoding.upper()} words (truncated?)"
                )
            self.checkpoints = [Checkpoint(self.header.data_offset, new_state(), -1)]
            self._scanned_to = self.header.data_offset  # checkpoints are complete up to here

    # -- DAT --------------------------------------------------------------------------------

    def _open_dat(self):
        path, off = self.path, self.header.data_offset
        if self._size < off + 2:
            raise InputError(f"{path}: DAT file ends before its event type and size bytes")
        with open(path, "rb") as f:
            f.seek(off)
            ev_type, ev_size = f.read(2)
        if ev_size != 8:
            raise InputError(f"{path}: DAT event size {ev_size} bytes, expected 8 (CD events)")
        n_bytes = self._size - off - 2
        if n_bytes % 8:
            raise InputError(f"{path}: {n_bytes} data bytes are not a whole number of 8-byte DAT events (truncated?)")
        self._n_dat = n_bytes // 8
        self._dat_offset = off + 2

    def _dat_records(self) -> np.ndarray:
        if self._n_dat == 0:
            return np.empty((0, 2), np.uint32)
        return np.memmap(self.path, np.dtype("<u4"), "r", self._dat_offset, (self._n_dat, 2))

    def _dat_slice(self, lo: int, hi: int) -> Decoded:
        rec = np.asarray(self._dat_records()[lo:hi])
        d = rec[:, 1]
        e = _empty()
        return e._replace(
            x=(d & np.uint32(0x3FFF)).astype(np.int32),
            y=((d >> np.uint32(14)) & np.uint32(0x3FFF)).astype(np.int32),
            t=rec[:, 0].astype(np.int64),
            p=((d >> np.uint32(28)) & np.uint32(0xF)).astype(np.uint8),
        )

    # -- RAW --------------------------------------------------------------------------------

    def _chunks(self, start: Checkpoint, record: bool = True) -> Iterator[tuple[int, Decoded, dict]]:
        """Decoded chunks from checkpoint `start` to the end: (byte offset, chunk, state after).
        New checkpoints are recorded as the scan passes the furthest point scanned before."""
        state, t_max = dict(start.state), start.t_max_before
        with open(self.path, "rb") as f:
            f.seek(start.offset)
            offset = start.offset
            while True:
                if record and offset == self._scanned_to and offset != self.checkpoints[-1].offset:
                    self.checkpoints.append(Checkpoint(offset, dict(state), t_max))
                buf = f.read(CHUNK_BYTES)
                if not buf:
                    return
                words = np.frombuffer(buf, self._dtype)
                if self.header.legacy:
                    words = (words << np.uint64(32)) | (words >> np.uint64(32))
                dec = self._decode(words, state)
                if dec.t.size:
                    t_max = max(t_max, int(dec.t.max()))
                offset += len(buf)
                if record and offset > self._scanned_to:
                    self._scanned_to = offset
                yield offset, dec, state

    def _time_high_word(self, i: int, words) -> tuple[int, int] | None:
        """EVT 2.x: (index, raw value) of the first TIME_HIGH word at or after word `i`."""
        n = words.shape[0]
        while i < n:
            block = np.asarray(words[i : i + SEEK_BLOCK])
            if self.header.legacy:
                block = (block << np.uint64(32)) | (block >> np.uint64(32))
            shift = np.uint64(60) if self._dtype.itemsize == 8 else np.uint32(28)
            hits = np.flatnonzero((block >> shift) == 8)
            if hits.size:
                word = int(block[hits[0]])
                value = (word >> 32) & 0x0FFFFFFF if self._dtype.itemsize == 8 else word & 0x0FFFFFFF
                return i + int(hits[0]), value
            i += SEEK_BLOCK
        return None

    def _bisect(self, t0_us: float) -> Checkpoint | None:
        """EVT 2.x: the first TIME_HIGH word whose time (its value << 6, us) reaches `t0_us`,
        found by bisection over the memory-mapped words (each TIME_HIGH word stands alone:
        every event after it is at least that late, every event before it earlier). None
        where the counter wraps inside the file (times are then not monotone in the words)."""
        n = (self._size - self.header.data_offset) // self._dtype.itemsize
        if n == 0:
            return None
        words = np.memmap(self.path, self._dtype, "r", self.header.data_offset, (n,))
        first, last = self._time_high_word(0, words), self._time_high_word(max(n - SEEK_BLOCK, 0), words)
        if first is None or last is None or last[1] < first[1]:
            return None
        target = max(int(np.floor(t0_us)), 0) >> 6
        lo, hi = 0, n  # smallest i whose next TIME_HIGH word reaches the target
        while lo < hi:
            mid = (lo + hi) // 2
            hit = self._time_high_word(mid, words)
            if hit is None or hit[1] >= target:
                hi = mid
            else:
                lo = hit[0] + 1
        hit = self._time_high_word(lo, words)
        if hit is None:
            return None
        return Checkpoint(self.header.data_offset + hit[0] * self._dtype.itemsize, new_state(), -1)

    def _resume_point(self, t0_us: float) -> Checkpoint:
        """The last known checkpoint before which every event is earlier than `t0_us`."""
        # t_max_before is a running maximum, so non-decreasing along the checkpoints
        k = bisect.bisect_left(self.checkpoints, t0_us, key=lambda cp: cp.t_max_before)
        return self.checkpoints[max(k - 1, 0)]

    def read(self, t_range_us: tuple[float, float] | None = None, *, events: bool = True,
             triggers: bool = False) -> Decoded:
        """Events (and trigger edges) with `t0 <= t < t1` us, or all of them.

        RAW: resumes from the last checkpoint before `t0` (EVT 2.x without one: from the
        TIME_HIGH word found by `_bisect`) and stops at the first chunk whose time-high base (a
        lower bound on every later time) reaches `t1`. DAT: bisection.
        """
        lo_us, hi_us = (-np.inf, np.inf) if t_range_us is None else t_range_us
        if self.header.encoding == "dat":
            if not events:
                return _empty()
            ts = self._dat_records()[:, 0] if self._n_dat else np.empty(0, np.uint32)
            n = self._n_dat
            lo = 0 if lo_us == -np.inf else h5_first_at_least(ts, lo_us, 0, n)
            hi = n if hi_us == np.inf else h5_first_at_least(ts, hi_us, lo, n)
            return self._dat_slice(lo, hi)
        parts = []
        shift = _TIME_HIGH_SHIFT[self.header.encoding]
        start = self._resume_point(lo_us) if events and not triggers else self.checkpoints[0]
        record = True
        if start.offset == self.header.data_offset and lo_us > 0 and self.header.encoding != "evt3":
            if (seek := self._bisect(lo_us)) is not None:
                start, record = seek, False  # off the checkpoint grid: record nothing
        for _, dec, state in self._chunks(start, record):
            keep = (dec.t >= lo_us) & (dec.t < hi_us)
            kt = (dec.trig_t >= lo_us) & (dec.trig_t < hi_us)
            part = Decoded(
                *(a[keep] if events else a[:0] for a in dec[:4]),
                *(a[kt] if triggers else a[:0] for a in dec[4:]),
            )
            if part.t.size or part.trig_t.size:
                parts.append(part)
            if state["th"] >= 0 and (state["th"] << shift) >= hi_us:
                break
        return concat(parts)

    def iter_chunks(self) -> Iterator[Decoded]:
        """Every chunk of the file in order (DAT: blocks of `CHUNK_BYTES // 8` records)."""
        if self.header.encoding == "dat":
            step = CHUNK_BYTES // 8
            for lo in range(0, self._n_dat, step):
                yield self._dat_slice(lo, min(lo + step, self._n_dat))
            return
        for _, dec, _ in self._chunks(self.checkpoints[0]):
            yield dec


# ------------------------------------------------------------------------------------------
# Readers (registered in `jaxdeblur.io`) and the public trigger and chunk readers


#: Extension -> format key, as `jaxdeblur.io` registers them.
FORMATS = {".raw": "raw", ".dat": "dat"}


def open_file(path: pathlib.Path, fmt: str) -> PropheseeFile:
    """The `PropheseeFile` of `path` read as format key `fmt` ("raw" or "dat")."""
    return PropheseeFile(path, fmt == "dat")


def _raw_events(pf: PropheseeFile, time_unit, t_range) -> RawEvents:
    unit = choose_time_unit(time_unit, "us", pf.path)
    t_range_us = None
    if t_range is not None:
        per_s = PER_SECOND[unit]
        # chunk selection only: the exact cut is made in seconds below (1 tick of slack)
        t_range_us = (t_range[0] * per_s - 1, t_range[1] * per_s + 1)
    dec = pf.read(t_range_us)
    raw = RawEvents(dec.x, dec.y, to_seconds(dec.t, unit), dec.p, pf.header.sensor_size)
    return clip_to_range(raw, t_range)


def read_raw(path: pathlib.Path, time_unit, t_range) -> RawEvents:
    """`jaxdeblur.io` reader of a RAW file (EVT 2.0, 2.1 or 3.0, from its header)."""
    return _raw_events(PropheseeFile(path, False), time_unit, t_range)


def read_dat(path: pathlib.Path, time_unit, t_range) -> RawEvents:
    """`jaxdeblur.io` reader of a DAT file."""
    return _raw_events(PropheseeFile(path, True), time_unit, t_range)


def write_refused(path: pathlib.Path, events) -> None:
    """Prophesee formats are read only."""
    raise InputError(f"{path}: cannot write Prophesee RAW/DAT; write .h5, .npz or .txt")


def _checked(path) -> tuple[pathlib.Path, str]:
    path = check_readable(path)
    return path, format_of(path, None, FORMATS, "Prophesee file")


def read_triggers(path: PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """External trigger edges of a Prophesee RAW file (EVT 2.0 / 2.1 / 3.0 EXT_TRIGGER words).

    Returns:
        `(t, channel, edge)`: `[n]` float64 s (the event clock), `[n]` int16 trigger channel
        id, `[n]` int8 edge (1 rising, 0 falling), in file order. A DAT file holds CD events
        only: empty arrays.

    The file is scanned once in chunks (bounded memory).
    """
    path, fmt = _checked(path)
    with wrap_errors(path, fmt):
        dec = open_file(path, fmt).read(events=False, triggers=True)
    return dec.trig_t / PER_SECOND["us"], dec.trig_channel, dec.trig_value.astype(np.int8)


def iter_events(path: PathLike, *, sensor_size: tuple[int, int] | None = None) -> Iterator[Events]:
    """The events of a Prophesee RAW or DAT file as a sequence of `Events` packets, one per
    decoded chunk (`CHUNK_BYTES` of words, so memory holds one chunk), in file order.

    `sensor_size` `(width, height)` px overrides the header's; a header without one needs it.
    Times are float64 s, as `read_events` returns them; chunks without events are skipped.
    """
    path, fmt = _checked(path)
    with wrap_errors(path, fmt):
        pf = open_file(path, fmt)
        size = sensor_size or pf.header.sensor_size
        if size is None:
            raise InputError(f"{path}: the header gives no sensor size; pass sensor_size=(width, height)")
        for dec in pf.iter_chunks():
            if dec.t.size:
                yield Events(dec.x, dec.y, dec.t / PER_SECOND["us"], dec.p, size, source=str(path))
