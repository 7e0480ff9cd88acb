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


def test_edi_with_the_true_threshold_recovers_the_sharp_frame(scene):
    psnr_in = peak_signal_noise_ratio(scene.sharp, scene.blurred, data_range=1)
    out, c = edi(scene.events, scene.blurred, scene.t_begin, scene.t_end, thresholds=np.array([0.2]))
    assert c == pytest.approx(0.2)
    assert peak_signal_noise_ratio(scene.sharp, out, data_range=1) > psnr_in + 10.0


def test_edi_threshold_search_improves_on_the_input(scene):
    psnr_in = peak_signal_noise_ratio(scene.sharp, scene.blurred, data_range=1)
    out, c = edi(scene.events, scene.blurred, scene.t_begin, scene.t_end)
    assert 0.1 <= c <= 0.5
    assert peak_signal_noise_ratio(scene.sharp, out, data_range=1) > psnr_in + 6.0
