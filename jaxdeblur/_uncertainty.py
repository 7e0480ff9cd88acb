"""The kernel's uncertainty, as equally likely draws of the kernel for Cho's expected misfit.

A kernel estimated from events is off by some displacement error `e(t)` of its trajectory.
Deconvolving with it as if it were exact inverts the blur where the true kernel and the
estimate disagree: ringing and ghost edges. Given draws of the kernel, Cho minimises the
expected misfit `E ||K x - b||^2 = ||E[K] x - b||^2 + sum_w Var[K(w)] |X(w)|^2`
(`deconvolve(..., kernel_samples=)`, `_deconv/_cho.py`): the mean kernel blurs, and the
draws' disagreement regularises exactly the frequencies where they disagree
(docs/algorithms.md#do-no-harm).

The draws perturb the estimated trajectory `d(t)` in two ways:
- from the events (`split_half_errors`): each half of two splits of the sensor estimates the
  kernel on its own; the full estimate's error is taken as `+-(d_1 - d_2) / 2` (two halves
  carry twice its variance each, their difference four times it). A spatially varying blur
  makes the halves disagree too, as it should: one kernel is then wrong somewhere.
- from a relative length prior `f` (`LENGTH_NODES`): `d(t) (1 + f z)` over five nodes `z` of
  unit variance, for errors the events cannot show (a pixel's bandwidth shortens every speed).
"""

import dataclasses

import numpy as np

from ._deconv import centre_pad
from ._errors import InputError
from ._estimate import KernelConfig, KernelEstimate, estimate_kernel, padded_window_length
from ._events import Events
from ._kernel import rasterise_kernel

#: Nodes `z` of the length prior's draws: evenly spaced, mean 0, variance 1.
LENGTH_NODES = np.arange(-2.0, 3.0) / np.sqrt(2.0)
#: The two splits of the sensor into halves (`sensor_halves`).
SPLITS = ("left/right", "top/bottom")


@dataclasses.dataclass(frozen=True)
class KernelUncertainty:
    """The draws of an estimated kernel's trajectory that the deconvolution averages over.

    Attributes:
        trajectory: `[M, 2]` px, the estimate's displacement relative to mid-exposure.
        perturbations: `[E, M, 2]` px, the split-half errors added to it (`split_half_errors`;
            one zero perturbation without the split-half term).
        length_fraction: the length prior's `f` (0 = none: one node).
        splits: the splits whose two halves both showed motion.
    """

    trajectory: np.ndarray
    perturbations: np.ndarray
    length_fraction: float
    splits: tuple[str, ...] = ()

    @property
    def n_draws(self) -> int:
        """`S`, the number of draws."""
        return (len(LENGTH_NODES) if self.length_fraction > 0 else 1) * len(self.perturbations)

    def draws(self) -> np.ndarray:
        """`[S, M, 2]` px, `S = E x` (5 nodes with a length prior, else 1): every
        `d (1 + f z) + e`."""
        nodes = LENGTH_NODES if self.length_fraction > 0 else np.zeros(1)
        scaled = self.trajectory[None] * (1.0 + self.length_fraction * nodes)[:, None, None]
        return (scaled[:, None] + self.perturbations[None]).reshape(-1, *self.trajectory.shape)

    def kernels(self, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """`(mean [k, k], draws [S, k, k])`: each draw rasterised (`rasterise_kernel`) on a
        pixel grid `scale` times finer, zero-padded (centred) to one odd side."""
        ks = [rasterise_kernel(d * scale) for d in self.draws()]
        side = max(k.shape[0] for k in ks)
        ks = np.stack([centre_pad(k, side) for k in ks])
        return ks.mean(axis=0), ks

    @property
    def split_half(self) -> np.ndarray:
        """`[2, 2]` px^2: the split-half errors' covariance (over draws and the exposure)."""
        e = self.perturbations.reshape(-1, 2)
        return e.T @ e / len(e)

    @property
    def length(self) -> np.ndarray:
        """`[2, 2]` px^2: the length prior's (`length_covariance`)."""
        return length_covariance(self.trajectory, self.length_fraction)

    @property
    def rms_px(self) -> float:
        """The rms displacement error of the draws, px (both terms)."""
        return float(np.sqrt(np.trace(self.split_half + self.length)))

    def to_report(self) -> dict:
        return {"rms_px": self.rms_px, "split_half_px2": self.split_half.tolist(),
                "length_px2": self.length.tolist(), "length_fraction": self.length_fraction,
                "splits": list(self.splits), "draws": self.n_draws}


def length_covariance(displacements: np.ndarray, fraction: float) -> np.ndarray:
    """`[2, 2]` px^2: the error covariance of a trajectory whose length is uncertain by the
    relative `fraction` (the error `f d(t)`; `displacements` `[M, 2]` px uniform in time)."""
    d = np.asarray(displacements, np.float64)
    return float(fraction) ** 2 * (d.T @ d) / max(len(d), 1)


def sensor_halves(events: Events) -> list[tuple[str, Events, Events]]:
    """The two splits of the sensor into halves: `(name, first half's events, second's)`."""
    w, h = events.sensor_size
    out = []
    for name, coord, size in zip(SPLITS, (events.x, events.y), (w, h)):
        first = np.asarray(coord) < size // 2
        out.append((name, events.subset(first), events.subset(~first)))
    return out


def split_half_errors(pairs: list[tuple[str, object, object]], times: np.ndarray) -> tuple[np.ndarray, tuple[str, ...]]:
    """`[4, M, 2]` px: `+-(d_1 - d_2) / 2` of each split whose halves both show motion, the
    halves' trajectories on the full estimate's `times` `[M]` s.

    Arguments:
        pairs: `(split name, first half's KernelEstimate, second's)` per split.

    Returns:
        The perturbations (a split that does not count is replaced by those of one that does;
        all zeros when none does: four draws always, so frames share one program) and the
        splits that count.
    """
    halves, used = [], []
    for name, a, b in pairs:
        if a.motion and b.motion:
            da, db = (np.stack([np.interp(times, e.trajectory.times, e.trajectory.displacements[:, i])
                                for i in range(2)], 1) for e in (a, b))
            halves.append(0.5 * (da - db))
            used.append(name)
    if not halves:
        return np.zeros((4, len(times), 2)), ()
    halves = (halves * 2)[:2]
    return np.stack([s * h for h in halves for s in (1.0, -1.0)]), tuple(used)


def estimate_uncertainty(
    events: Events, t_begin: float, t_end: float, estimate: KernelEstimate, *, config: KernelConfig,
    split_half: bool, length_fraction: float, min_length: int | None = None,
) -> KernelUncertainty:
    """The draws of `estimate` (the translation route's, from `events` over `[t_begin, t_end]`
    s with `config`).

    Arguments:
        split_half: estimate each half of the two `sensor_halves` splits (four more solves,
            padded to the full estimate's window length: the same compiled program) for
            `split_half_errors`.
        length_fraction: the length prior's `f` (0 = none).
        min_length: as `estimate_kernel`.
    """
    if not (np.isfinite(length_fraction) and length_fraction >= 0.0):
        raise InputError(f"length uncertainty must be a finite fraction >= 0, got {length_fraction}")
    times, d = estimate.trajectory.times, np.asarray(estimate.trajectory.displacements, np.float64)
    perturbations, used = np.zeros((1, len(times), 2)), ()
    if split_half:
        perturbations = np.zeros((4, len(times), 2))
        if estimate.motion:
            pad = max(padded_window_length(events, t_begin, t_end, config), min_length or 0)
            pairs = [(name, estimate_kernel(a, t_begin, t_end, config=config, min_length=pad),
                      estimate_kernel(b, t_begin, t_end, config=config, min_length=pad))
                     for name, a, b in sensor_halves(events)]
            perturbations, used = split_half_errors(pairs, times)
    return KernelUncertainty(d, perturbations, float(length_fraction), used)
