"""How far to trust a restoration: the kernel's positional uncertainty, and the restored detail
it leaves standing.

A kernel whose trajectory is off by a displacement error `e` (px) puts the restored detail at
spatial frequency `w` (rad/px) out of phase by `w . e`. Over a Gaussian error of covariance
`S`, the detail's expected agreement with the truth is `exp(-w' S w / 2)`, the error's
characteristic function. `trust_blend` keeps each frequency of the restoration's change to the
frame by that factor: the frame's own content stands where the kernel cannot be trusted, the
restoration where it can (docs/algorithms.md#do-no-harm).

`S` comes from the events (`split_half_covariance`: two halves of the sensor estimate the
kernel apart; their disagreement is the full estimate's error, spatially varying blur included)
and from a relative length prior (`length_covariance`: the trajectory scaled by `1 +- f`).
"""

import dataclasses

import numpy as np

from ._errors import InputError
from ._estimate import KernelConfig, KernelEstimate, estimate_kernel, padded_window_length
from ._events import Events


@dataclasses.dataclass(frozen=True)
class KernelUncertainty:
    """The covariance of the kernel trajectory's displacement error that `trust_blend` uses.

    Attributes:
        covariance: `[2, 2]` px^2 (x, y), `split_half + length`.
        split_half: `[2, 2]` px^2 from the events (`split_half_covariance`); zeros when not
            estimated.
        length: `[2, 2]` px^2 from the relative length prior (`length_covariance`).
        length_fraction: the prior's `f`.
        splits: the sensor splits whose two halves both showed motion (`"left/right"`,
            `"top/bottom"`); the split-half term averages over them.
    """

    covariance: np.ndarray
    split_half: np.ndarray
    length: np.ndarray
    length_fraction: float
    splits: tuple[str, ...] = ()

    @property
    def rms_px(self) -> float:
        """`sqrt(trace(covariance))`: the rms displacement error, px."""
        return float(np.sqrt(max(np.trace(self.covariance), 0.0)))

    def scaled(self, scale: float) -> "KernelUncertainty":
        """The same uncertainty on a pixel grid `scale` times finer (a hybrid rig's frame)."""
        s2 = float(scale) ** 2
        return dataclasses.replace(self, covariance=self.covariance * s2, split_half=self.split_half * s2,
                                   length=self.length * s2)

    def to_report(self) -> dict:
        return {"covariance_px2": self.covariance.tolist(), "rms_px": self.rms_px,
                "split_half_px2": self.split_half.tolist(), "length_px2": self.length.tolist(),
                "length_fraction": self.length_fraction, "splits": list(self.splits)}


def _second_moment(d: np.ndarray) -> np.ndarray:
    d = np.asarray(d, np.float64)
    return d.T @ d / max(len(d), 1)


def length_covariance(displacements: np.ndarray, fraction: float) -> np.ndarray:
    """`[2, 2]` px^2: the error covariance of a trajectory whose length is uncertain by the
    relative `fraction` (the error `f d(t)`, averaged over the exposure).

    Arguments:
        displacements: `[M, 2]` px relative to mid-exposure, sampled uniformly in time.
        fraction: `f >= 0`.
    """
    return float(fraction) ** 2 * _second_moment(displacements)


SPLITS = ("left/right", "top/bottom")


def sensor_halves(events: Events) -> list[tuple[str, Events, Events]]:
    """The two splits of the sensor into halves: `(name, first half's events, second's)`."""
    w, h = events.sensor_size
    out = []
    for name, coord, size in (("left/right", events.x, w), ("top/bottom", events.y, h)):
        first = np.asarray(coord) < size // 2
        out.append((name, events.subset(first), events.subset(~first)))
    return out


def split_half_covariance(pairs: list[tuple[str, object, object]], times: np.ndarray) -> tuple[np.ndarray, tuple[str, ...]]:
    """`[2, 2]` px^2: the full estimate's error covariance from its halves' disagreement.

    Two halves of the events, each with half the evidence, estimate the trajectory with errors
    of twice the full estimate's variance; their difference then has four times it. Splits
    where either half shows no motion (too few events) are left out.

    Arguments:
        pairs: `(split name, first half's KernelEstimate, second's)` per split.
        times: `[M]` s, the full estimate's dense trajectory times (uniform).

    Returns:
        The covariance (zeros when no split counts) and the splits that count.
    """
    covs, used = [], []
    for name, a, b in pairs:
        if not (a.motion and b.motion):
            continue
        da = np.stack([np.interp(times, a.trajectory.times, a.trajectory.displacements[:, i]) for i in range(2)], 1)
        db = np.stack([np.interp(times, b.trajectory.times, b.trajectory.displacements[:, i]) for i in range(2)], 1)
        covs.append(_second_moment(da - db) / 4.0)
        used.append(name)
    return (np.mean(covs, axis=0) if covs else np.zeros((2, 2))), tuple(used)


def trust_blend(frame: np.ndarray, restored: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """`frame + G * (restored - frame)`, `G` the Gaussian low-pass of covariance `covariance`.

    In the Fourier domain `G(w) = exp(-w' S w / 2)` (w in rad/px, `S` = `covariance`): the
    restoration's change to the frame is kept where the kernel's displacement error keeps it in
    phase. The change is mirrored at the borders before filtering.

    Arguments:
        frame: `[h, w]` or `[h, w, 3]`, the deconvolution's input.
        restored: its restoration, the same shape.
        covariance: `[2, 2]` px^2, `(x, y)` order, symmetric positive semi-definite.

    Returns:
        float32, the shape of `frame`; `restored` itself when `covariance` is zero.
    """
    frame, restored = np.asarray(frame, np.float32), np.asarray(restored, np.float32)
    s = np.asarray(covariance, np.float64)
    if frame.shape != restored.shape or s.shape != (2, 2):
        raise InputError(f"trust_blend: frame {frame.shape}, restored {restored.shape}, covariance {s.shape}")
    if not np.all(np.isfinite(s)) or np.min(np.linalg.eigvalsh(0.5 * (s + s.T))) < -1e-9:
        raise InputError(f"trust_blend: covariance must be symmetric positive semi-definite, got {s.tolist()}")
    if not np.any(s):
        return restored
    h, w = frame.shape[:2]
    pad = int(np.ceil(3.0 * np.sqrt(max(s[0, 0], s[1, 1], 0.0)))) + 1
    change = restored - frame
    widths = ((pad, pad), (pad, pad)) + (((0, 0),) if change.ndim == 3 else ())
    change = np.pad(change, widths, mode="symmetric")
    fy = 2.0 * np.pi * np.fft.fftfreq(change.shape[0])[:, None]
    fx = 2.0 * np.pi * np.fft.rfftfreq(change.shape[1])[None, :]
    gain = np.exp(-0.5 * (s[0, 0] * fx**2 + (s[0, 1] + s[1, 0]) * fx * fy + s[1, 1] * fy**2))
    if change.ndim == 3:
        gain = gain[..., None]
    kept = np.fft.irfft2(np.fft.rfft2(change, axes=(0, 1)) * gain, s=change.shape[:2], axes=(0, 1))
    return (frame + kept[pad:pad + h, pad:pad + w]).astype(np.float32)


def estimate_uncertainty(
    events: Events, t_begin: float, t_end: float, estimate: KernelEstimate, *, config: KernelConfig,
    split_half: bool, length_fraction: float, min_length: int | None = None,
) -> KernelUncertainty:
    """The uncertainty of `estimate` (the translation route's, from `events` over
    `[t_begin, t_end]` s with `config`).

    Arguments:
        split_half: estimate each half of the two `sensor_halves` splits (four more solves,
            padded to the full estimate's window length: the same compiled program) and add
            `split_half_covariance`.
        length_fraction: `f` of `length_covariance` (0 = none).
        min_length: as `estimate_kernel`.
    """
    if not (np.isfinite(length_fraction) and length_fraction >= 0.0):
        raise InputError(f"length uncertainty must be a finite fraction >= 0, got {length_fraction}")
    times, d = estimate.trajectory.times, estimate.trajectory.displacements
    length = length_covariance(d, length_fraction)
    split, used = np.zeros((2, 2)), ()
    if split_half and estimate.motion:
        pad = max(padded_window_length(events, t_begin, t_end, config), min_length or 0)
        pairs = [(name, estimate_kernel(a, t_begin, t_end, config=config, min_length=pad),
                  estimate_kernel(b, t_begin, t_end, config=config, min_length=pad))
                 for name, a, b in sensor_halves(events)]
        split, used = split_half_covariance(pairs, times)
    return KernelUncertainty(split + length, split, length, float(length_fraction), used)
