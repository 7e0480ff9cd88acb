"""The event packet: host-side arrays, validated once at construction.

Conventions (docs/contract.md#1-conventions): `x` is the column `0..W-1`, `y` the row `0..H-1`, `t` in seconds
(float64), polarity `+1/-1` (int8), `sensor_size = (width, height)`.

Ordering rule: timestamps must be non-decreasing. Unsorted input is sorted (stable, so
simultaneous events keep their order) and a `UnsortedEventsWarning` is issued; pass
`sort=False` to refuse unsorted input instead.
"""

import warnings

import equinox as eqx
import numpy as np

from ._errors import InputError


class UnsortedEventsWarning(UserWarning):
    """Events were not in time order and have been sorted."""


def normalise_polarity(p: np.ndarray, *, source: str = "events") -> np.ndarray:
    """Map a polarity array in any accepted encoding to int8 `+1/-1`.

    Accepted encodings: booleans, `{0, 1}` and `{-1, +1}` (any integer or float dtype holding
    exactly those values). Anything else is an `InputError` naming `source`.
    """
    p = np.asarray(p)
    if p.dtype == np.bool_:
        return np.where(p, np.int8(1), np.int8(-1))
    if p.size == 0:
        return p.astype(np.int8)
    if np.issubdtype(p.dtype, np.floating) and not np.all(np.isfinite(p)):
        raise InputError(f"{source}: polarity contains NaN or inf")
    values = np.unique(p)
    if np.all(np.isin(values, (0, 1))):
        return np.where(p > 0, np.int8(1), np.int8(-1))
    if np.all(np.isin(values, (-1, 1))):
        return p.astype(np.int8, copy=False)
    shown = ", ".join(str(v) for v in values[:5])
    raise InputError(
        f"{source}: polarity values must be 0/1, -1/+1 or booleans, found {{{shown}}}"
    )


class Events(eqx.Module):
    """A packet of events from one sensor.

    Attributes:
        x: `[n]` int32, column in px, `0..width-1`.
        y: `[n]` int32, row in px, `0..height-1`.
        t: `[n]` float64, time in s, non-decreasing.
        p: `[n]` int8, polarity `+1/-1`.
        sensor_size: `(width, height)` in px.

    A registered pytree (an `eqx.Module`): the arrays are leaves, `sensor_size` is static.
    Validation runs in `__init__` only, so transforms that rebuild the pytree are unaffected.
    """

    x: np.ndarray
    y: np.ndarray
    t: np.ndarray
    p: np.ndarray
    sensor_size: tuple[int, int] = eqx.field(static=True)

    def __init__(self, x, y, t, p, sensor_size=None, *, source: str = "events", sort: bool = True):
        x = np.asarray(x)
        y = np.asarray(y)
        t = np.asarray(t, dtype=np.float64)
        n = t.shape[0] if t.ndim == 1 else -1
        for name, arr in (("x", x), ("y", y), ("t", t), ("p", np.asarray(p))):
            if arr.ndim != 1 or arr.shape[0] != n:
                raise InputError(
                    f"{source}: fields x, y, t, p must be 1-D arrays of one length; "
                    f"{name} has shape {arr.shape}, t has {t.shape}"
                )
        for name, arr in (("x", x), ("y", y), ("t", t)):
            if arr.dtype.kind not in "iuf":
                raise InputError(f"{source}: {name} must be numeric, got dtype {arr.dtype}")
            if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
                raise InputError(f"{source}: {name} contains NaN or inf")
        for name, arr in (("x", x), ("y", y)):
            if arr.dtype.kind == "f" and np.any(arr != np.round(arr)):
                raise InputError(f"{source}: {name} must hold whole pixel coordinates")
        p = normalise_polarity(p, source=source)
        x = x.astype(np.int32, copy=False)
        y = y.astype(np.int32, copy=False)

        if sensor_size is None:
            if n == 0:
                raise InputError(f"{source}: sensor size is needed for an empty event set")
            sensor_size = (int(x.max()) + 1, int(y.max()) + 1)
        width, height = (int(s) for s in sensor_size)
        if width <= 0 or height <= 0:
            raise InputError(f"{source}: sensor size must be positive, got {sensor_size}")
        if n and (x.min() < 0 or x.max() >= width or y.min() < 0 or y.max() >= height):
            bad = int(np.count_nonzero((x < 0) | (x >= width) | (y < 0) | (y >= height)))
            raise InputError(
                f"{source}: {bad} events lie outside the {width}x{height} sensor "
                f"(x in [{x.min()}, {x.max()}], y in [{y.min()}, {y.max()}])"
            )

        if n > 1 and np.any(t[1:] < t[:-1]):
            if not sort:
                raise InputError(f"{source}: timestamps are not sorted")
            warnings.warn(
                f"{source}: timestamps were not sorted; sorted them (stable)",
                UnsortedEventsWarning,
                stacklevel=2,
            )
            order = np.argsort(t, kind="stable")
            x, y, t, p = x[order], y[order], t[order], p[order]

        self.x, self.y, self.t, self.p = x, y, t, p
        self.sensor_size = (width, height)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def width(self) -> int:
        return self.sensor_size[0]

    @property
    def height(self) -> int:
        return self.sensor_size[1]

    def time_slice(self, t_begin: float, t_end: float) -> "Events":
        """Events with `t_begin <= t < t_end` (s), by binary search on the sorted `t`."""
        i0, i1 = np.searchsorted(self.t, [t_begin, t_end], side="left")
        return _unchecked(self.x[i0:i1], self.y[i0:i1], self.t[i0:i1], self.p[i0:i1], self.sensor_size)

    def subset(self, mask: np.ndarray) -> "Events":
        """The events where the boolean `mask` `[n]` is True, in their order, on the same sensor."""
        mask = np.asarray(mask, bool)
        return _unchecked(self.x[mask], self.y[mask], self.t[mask], self.p[mask], self.sensor_size)

    def retimed(self, t: np.ndarray) -> "Events":
        """The same events at the times `t` `[n]` (s, finite), re-sorted by them (stable)."""
        order = np.argsort(t, kind="stable")
        return _unchecked(self.x[order], self.y[order], np.asarray(t, np.float64)[order], self.p[order],
                          self.sensor_size)


def pixel_order(x, y, t, p, sensor_width: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`(order, keys, times)`: the events `x, y, t, p` `[n]` (any order) grouped by pixel and
    polarity, in time order within each group: `order` indexes the inputs, `keys` `[n]` are the
    groups' ids in that order (equal neighbours: one pixel and polarity), `times` (s, float64)."""
    key = (np.asarray(y, np.int64) * int(sensor_width) + np.asarray(x, np.int64)) * 2 + (np.asarray(p) > 0)
    t = np.asarray(t, np.float64)
    # A stable sort by key of the time-ordered events, as a radix sort on 16-bit digits of the
    # key (numpy sorts uint16 stably by counting): 2 to 3 times faster than `np.lexsort`.
    order = np.arange(t.size) if np.all(t[1:] >= t[:-1]) else np.argsort(t, kind="stable")
    top = int(key.max()) if key.size else 0
    shift = 0
    while shift == 0 or top >> shift:
        digit = ((key[order] >> shift) & 0xFFFF).astype(np.uint16)
        order = order[np.argsort(digit, kind="stable")]
        shift += 16
    return order, key[order], t[order]


def _unchecked(x, y, t, p, sensor_size) -> Events:
    """Build an `Events` from arrays already known to be valid (slices of a valid packet)."""
    ev = object.__new__(Events)
    object.__setattr__(ev, "x", x)
    object.__setattr__(ev, "y", y)
    object.__setattr__(ev, "t", t)
    object.__setattr__(ev, "p", p)
    object.__setattr__(ev, "sensor_size", tuple(sensor_size))
    return ev
