import numpy as np
import pytest
from skimage.metrics import peak_signal_noise_ratio

from jaxdeblur import Events, simulate
from jaxdeblur._baselines.edi import edi, signed_event_counts


def test_signed_counts_match_a_direct_count():
    rng = np.random.default_rng(0)
    n = 500
    ev = Events(rng.integers(0, 5, n), rng.integers(0, 4, n), np.sort(rng.uniform(0, 1, n)),
                rng.choice([-1, 1], n), sensor_size=(5, 4))
    t_ref, m = 0.37, 8
    got = signed_event_counts(ev, 0.0, 1.0, t_ref, m)
    samples = (np.arange(m) + 0.5) / m
    want = np.zeros((m, 4, 5))
    for j, s in enumerate(samples):
        lo, hi, sign = (t_ref, s, 1) if s > t_ref else (s, t_ref, -1)
        sel = (ev.t >= lo) & (ev.t < hi)
        np.add.at(want[j], (ev.y[sel], ev.x[sel]), sign * ev.p[sel])
    np.testing.assert_array_equal(got, want)


@pytest.fixture(scope="module")
def scene():
    return simulate("camera", "circle", sensor_size=(128, 96), blur_length=24.0, seed=1)


def _normalised_sparsity(img: np.ndarray) -> float:
    """`||grad L||_1 / ||grad L||_2` over forward differences: the energy `edi` minimises."""
    g = np.concatenate([np.abs(np.diff(img, axis=0)).ravel(), np.abs(np.diff(img, axis=1)).ravel()])
    g = g.astype(np.float64)
    return float(g.sum() / np.sqrt((g * g).sum()))


def _edi(scene, thresholds=None):
    return edi(scene.events, scene.blurred, scene.t_begin, scene.t_end,
               thresholds=None if thresholds is None else np.array(thresholds))


def test_edi_with_the_true_threshold_recovers_the_sharp_frame(scene):
    psnr_in = peak_signal_noise_ratio(scene.sharp, scene.blurred, data_range=1)
    out, c = _edi(scene, [0.2])
    assert c == pytest.approx(0.2)
    # measured +13.0 dB (the simulator's threshold is 0.2; 0.15 and 0.25 give +10.1 and +11.8)
    assert peak_signal_noise_ratio(scene.sharp, out, data_range=1) > psnr_in + 12.0


def test_edi_picks_the_candidate_of_least_sparsity(scene):
    """Of several candidates, the one whose restored frame has the least normalised sparsity
    (computed here from each candidate's own restoration) wins, and its frame is returned."""
    candidates = [0.1, 0.2, 0.3, 0.4, 0.5]
    energies = [_normalised_sparsity(_edi(scene, [c])[0]) for c in candidates]
    out, c = _edi(scene, candidates)
    assert c == pytest.approx(candidates[int(np.argmin(energies))])
    # measured 0.3: an interior candidate (the energy is not monotone in c on this scene)
    assert c == pytest.approx(0.3)
    np.testing.assert_array_equal(out, _edi(scene, [c])[0])


def test_edi_threshold_search_improves_on_the_input(scene):
    psnr_in = peak_signal_noise_ratio(scene.sharp, scene.blurred, data_range=1)
    out, c = _edi(scene)
    # The default grid (41 values in [0.1, 0.5]): measured 0.31, above the simulator's 0.2
    # (the sparsity prior prefers a slightly over-sharpened frame), +8.85 dB.
    assert c == pytest.approx(0.31, abs=0.021)
    assert peak_signal_noise_ratio(scene.sharp, out, data_range=1) > psnr_in + 8.0
