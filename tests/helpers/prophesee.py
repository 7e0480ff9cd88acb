"""Encoders of Prophesee RAW (EVT 2.0, 2.1, 3.0) and DAT byte streams, written from the
published format specifications (independently of the package's decoders), for fixtures.

Input: events as integer arrays `x, y, t_us, p` (p 0/1), sorted by `(t, y, p, x)` so that the
vectorised formats (EVT 2.1 groups, EVT 3.0 vectors) decode back in the same order, and
optional triggers `(t_us, channel, value)`.
"""

import numpy as np


def canonical(x, y, t_us, p):
    """The events sorted by (t, y, p, x), duplicates of (t, x, y, p) removed."""
    x, y, t_us, p = (np.asarray(a, np.int64) for a in (x, y, t_us, p))
    order = np.lexsort((x, p, y, t_us))
    x, y, t_us, p = x[order], y[order], t_us[order], p[order]
    keep = np.ones(x.shape[0], bool)
    keep[1:] = (np.diff(t_us) != 0) | (np.diff(y) != 0) | (np.diff(p) != 0) | (np.diff(x) != 0)
    return x[keep], y[keep], t_us[keep], p[keep]


def _merge(t_ev, t_tr):
    """Order of events (kind 0) and triggers (kind 1) by time, events first on ties."""
    kind = np.concatenate([np.zeros(len(t_ev), np.int64), np.ones(len(t_tr), np.int64)])
    idx = np.concatenate([np.arange(len(t_ev)), np.arange(len(t_tr))])
    t = np.concatenate([np.asarray(t_ev, np.int64), np.asarray(t_tr, np.int64)])
    order = np.lexsort((kind, t))
    return t[order], kind[order], idx[order]


def _with_time_high(items, t, high_word, shift):
    """`items` (one word per item, time `t`) with a time-high word before each item whose
    `t >> shift` differs from the previous one (and before the first)."""
    high = t >> shift
    change = np.ones(len(t), bool)
    change[1:] = high[1:] != high[:-1]
    out = np.empty(len(t) + int(change.sum()), items.dtype)
    pos = np.arange(len(t)) + np.cumsum(change)
    out[pos] = items
    out[pos[change] - 1] = high_word(high[change])
    return out


def header(lines):
    return "".join(f"% {line}\n" for line in lines).encode() + b"% end\n"


def encode_evt2(x, y, t_us, p, sensor_size, triggers=None, header_lines=None):
    tt, tc, tv = (np.asarray(a, np.int64) for a in (triggers or ([], [], [])))
    t, kind, idx = _merge(t_us, tt)
    ev = kind == 0
    words = np.empty(len(t), np.uint64)
    e = idx[ev]
    words[ev] = (np.asarray(p)[e] << 28) | ((t[ev] & 0x3F) << 22) | (np.asarray(x)[e] << 11) | np.asarray(y)[e]
    g = idx[~ev]
    words[~ev] = (0xA << 28) | ((t[~ev] & 0x3F) << 22) | (tc[g] << 8) | tv[g]
    words = _with_time_high(words, t, lambda h: (8 << 28) | (h & 0x0FFFFFFF), 6)
    lines = header_lines or ["evt 2.0", f"geometry {sensor_size[0]}x{sensor_size[1]}"]
    return header(lines) + words.astype("<u4").tobytes()


def encode_evt21(x, y, t_us, p, sensor_size, triggers=None, header_lines=None, legacy=False):
    x, y, t_us, p = (np.asarray(a, np.int64) for a in (x, y, t_us, p))
    # groups: consecutive events of one time, row, polarity and 32-pixel block
    block = x // 32
    new = np.ones(len(x), bool)
    new[1:] = (np.diff(t_us) != 0) | (np.diff(y) != 0) | (np.diff(p) != 0) | (np.diff(block) != 0)
    starts = np.flatnonzero(new)
    masks = np.bitwise_or.reduceat(np.left_shift(1, x % 32).astype(np.uint64), starts) if len(x) else np.empty(0, np.uint64)
    gt, gy, gp, gx = t_us[starts], y[starts], p[starts], block[starts] * 32
    tt, tc, tv = (np.asarray(a, np.int64) for a in (triggers or ([], [], [])))
    t, kind, idx = _merge(gt, tt)
    ev = kind == 0
    words = np.empty(len(t), np.uint64)
    e = idx[ev]
    words[ev] = ((gp[e].astype(np.uint64) << np.uint64(60)) | ((t[ev] & 0x3F).astype(np.uint64) << np.uint64(54))
                 | (gx[e].astype(np.uint64) << np.uint64(43)) | (gy[e].astype(np.uint64) << np.uint64(32)) | masks[e])
    g = idx[~ev]
    words[~ev] = ((np.uint64(0xA) << np.uint64(60)) | ((t[~ev] & 0x3F).astype(np.uint64) << np.uint64(54))
                  | (tc[g].astype(np.uint64) << np.uint64(40)) | (tv[g].astype(np.uint64) << np.uint64(32)))
    words = _with_time_high(words, t, lambda h: (np.uint64(8) << np.uint64(60)) | ((h & 0x0FFFFFFF).astype(np.uint64) << np.uint64(32)), 6)
    if legacy:
        words = (words << np.uint64(32)) | (words >> np.uint64(32))
    fmt = "EVT21;endianness=legacy" if legacy else "EVT21"
    lines = header_lines or [f"format {fmt};height={sensor_size[1]};width={sensor_size[0]}"]
    return header(lines) + words.astype("<u8").tobytes()


def encode_evt3(x, y, t_us, p, sensor_size, triggers=None, header_lines=None):
    """EVT 3.0 words: time high/low when they change, ADDR_Y when the row changes, then per
    run of one row and polarity: a lone event as ADDR_X, else VECT_BASE_X + VECT_12 (+ VECT_8
    for what lies in the next 8 pixels)."""
    x, y, t_us, p = (np.asarray(a, np.int64) for a in (x, y, t_us, p))
    tt, tc, tv = (np.asarray(a, np.int64) for a in (triggers or ([], [], [])))
    out = []
    cur_high = cur_low = cur_y = None  # cur_high: t >> 12, unwrapped

    def set_time(t):
        # as a sensor does: one TIME_HIGH per 4096 us period passed, so 24-bit wraps show
        nonlocal cur_high, cur_low
        high = t >> 12
        if high != cur_high:
            first = high if cur_high is None else cur_high + 1
            out.extend((0x8 << 12) | (h & 0xFFF) for h in range(first, high + 1))
            cur_high, cur_low = high, None
        if (t & 0xFFF) != cur_low:
            out.append((0x6 << 12) | (t & 0xFFF))
            cur_low = t & 0xFFF

    ti = 0
    i, n = 0, len(x)
    while i < n or ti < len(tt):
        if ti < len(tt) and (i >= n or tt[ti] < t_us[i]):
            set_time(int(tt[ti]))
            out.append((0xA << 12) | (int(tc[ti]) << 8) | int(tv[ti]))
            ti += 1
            continue
        t, yy, pp = int(t_us[i]), int(y[i]), int(p[i])
        j = i
        while j < n and t_us[j] == t and y[j] == yy and p[j] == pp:
            j += 1
        set_time(t)
        if yy != cur_y:
            out.append(yy)  # EVT_ADDR_Y, type 0
            cur_y = yy
        xs = [int(v) for v in x[i:j]]
        k = 0
        while k < len(xs):
            base = xs[k]
            run = [v for v in xs[k:] if v < base + 20]
            if len(run) == 1:
                out.append((0x2 << 12) | (pp << 11) | base)
                k += 1
                continue
            out.append((0x3 << 12) | (pp << 11) | base)
            m12 = sum(1 << (v - base) for v in run if v < base + 12)
            out.append((0x4 << 12) | m12)
            m8 = sum(1 << (v - base - 12) for v in run if v >= base + 12)
            if m8:
                out.append((0x5 << 12) | m8)
            k += len(run)
        i = j
    lines = header_lines or [f"format EVT3;height={sensor_size[1]};width={sensor_size[0]}"]
    return header(lines) + np.array(out, "<u2").tobytes()


def encode_dat(x, y, t_us, p, sensor_size):
    lines = ["Data file containing CD events.", "Version 2", f"Width {sensor_size[0]}", f"Height {sensor_size[1]}"]
    head = "".join(f"% {line}\n" for line in lines).encode() + bytes([0x0C, 8])
    rec = np.empty((len(x), 2), "<u4")
    rec[:, 0] = t_us
    rec[:, 1] = np.asarray(x) | (np.asarray(y) << 14) | (np.asarray(p) << 28)
    return head + rec.tobytes()


ENCODERS = {"evt2": encode_evt2, "evt21": encode_evt21, "evt3": encode_evt3}
