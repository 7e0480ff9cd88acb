"""psnr / ssim wrappers and kernel_ncc, against numpy and scikit-image references."""

import numpy as np
import pytest
import skimage.metrics

import jaxdeblur
from jaxdeblur import InputError, kernel_ncc, psnr, ssim


@pytest.fixture(scope="module")
def pair():
    rng = np.random.default_rng(0)
    ref = rng.random((40, 50))
    img = np.clip(ref + 0.05 * rng.standard_normal(ref.shape), 0, 1)
    return img, ref


def test_public_names():
    for name in ("psnr", "ssim", "kernel_ncc", "edge_agreement"):
        assert callable(getattr(jaxdeblur, name))


def test_psnr_matches_formula(pair):
    img, ref = pair
    mse = np.mean((img - ref) ** 2)
    assert psnr(img, ref) == pytest.approx(10 * np.log10(1 / mse), rel=1e-12)
    b = 5
    mse_b = np.mean((img[b:-b, b:-b] - ref[b:-b, b:-b]) ** 2)
    assert psnr(img, ref, border=b) == pytest.approx(10 * np.log10(1 / mse_b), rel=1e-12)


def test_psnr_data_range_is_one():
    # A float image whose values happen to span [0.2, 0.4] is still scored with peak 1.
    ref = np.full((10, 10), 0.3)
    img = ref + 0.1
    assert psnr(img, ref) == pytest.approx(20.0, abs=1e-9)


def test_ssim_matches_skimage(pair):
    img, ref = pair
    assert ssim(img, ref) == pytest.approx(
        skimage.metrics.structural_similarity(ref, img, data_range=1.0), rel=1e-12
    )
    assert ssim(ref, ref) == pytest.approx(1.0)
    rgb_ref = np.stack([ref, ref[::-1], ref[:, ::-1]], -1)
    rgb_img = np.stack([img, img[::-1], img[:, ::-1]], -1)
    assert ssim(rgb_img, rgb_ref) == pytest.approx(
        skimage.metrics.structural_similarity(rgb_ref, rgb_img, data_range=1.0, channel_axis=-1)
    )
    assert ssim(img, ref, border=4) == pytest.approx(
        skimage.metrics.structural_similarity(ref[4:-4, 4:-4], img[4:-4, 4:-4], data_range=1.0)
    )


def test_metric_errors(pair):
    img, ref = pair
    with pytest.raises(InputError, match="shape"):
        psnr(img[:-1], ref)
    with pytest.raises(InputError, match="border"):
        ssim(img, ref, border=30)


def _line_kernel(k=9):
    K = np.zeros((k, k))
    c = k // 2
    K[c, c:] = 1.0  # one-sided: content moving right from the centre
    return K / K.sum()


def test_kernel_ncc_identity_padding_and_shift():
    K = _line_kernel()
    assert kernel_ncc(K, K) == pytest.approx(1.0)
    # Zero padding (centred) changes nothing: the centre pixel keeps meaning zero displacement.
    assert kernel_ncc(np.pad(K, 6), K) == pytest.approx(1.0)
    # The mirrored kernel (a flipped convention) shares only the centre pixel.
    flipped = K[::-1, ::-1]
    expected = np.sum(K * flipped) / (np.linalg.norm(K) ** 2)
    assert kernel_ncc(flipped, K) == pytest.approx(expected)
    assert kernel_ncc(flipped, K) < 0.25
    # A one-pixel displacement of the same shape loses score (no search over shifts).
    shifted = np.roll(K, 1, axis=0)
    assert kernel_ncc(shifted, K) == pytest.approx(0.0, abs=1e-12)


def test_kernel_ncc_rejects_even():
    with pytest.raises(InputError, match="odd"):
        kernel_ncc(np.ones((4, 4)), np.ones((3, 3)))


def test_edge_agreement_prefers_the_sharp_frame_and_ignores_brightness():
    import cv2
    import scipy.ndimage

    from jaxdeblur import edge_agreement

    sim = jaxdeblur.simulate("camera", "circle", sensor_size=(96, 72), blur_length=20.0, seed=0)
    mid, h = 0.5 * (sim.t_begin + sim.t_end), 0.04 * (sim.t_end - sim.t_begin)
    sharp = edge_agreement(sim.sharp, sim.events, mid, h)
    blurred = edge_agreement(sim.blurred, sim.events, mid, h)
    assert sharp > blurred + 0.1, (sharp, blurred)  # measured 0.558 against 0.347
    # The numpy reference: Pearson correlation of the smoothed gradient magnitude and the
    # smoothed count image of the slice, inside a 4 px border.
    sl = sim.events.time_slice(mid - h, mid + h)
    counts = np.zeros((72, 96))
    np.add.at(counts, (sl.y, sl.x), 1.0)
    g = scipy.ndimage.gaussian_gradient_magnitude(sim.sharp.astype(np.float64), 1.0)[4:-4, 4:-4]
    c = scipy.ndimage.gaussian_filter(counts, 1.0)[4:-4, 4:-4]
    assert sharp == pytest.approx(np.corrcoef(g.ravel(), c.ravel())[0, 1], abs=1e-12)
    # A brighter, lower-contrast copy scores the same; a 2x frame is scored on the sensor grid.
    assert edge_agreement(0.2 + 0.5 * sim.sharp, sim.events, mid, h) == pytest.approx(sharp, abs=1e-6)  # float32 frame: 1.7e-9
    up = cv2.resize(sim.sharp, (192, 144), interpolation=cv2.INTER_LINEAR)
    assert edge_agreement(up, sim.events, mid, h) == pytest.approx(sharp, abs=0.01)  # measured 0.0044
    with pytest.raises(InputError, match="half_window"):
        edge_agreement(sim.sharp, sim.events, mid, 0.0)


def test_event_edge_map_matches_a_numpy_splat_and_lands_on_the_sharp_edges():
    import scipy.ndimage

    from jaxdeblur import event_edge_map

    sim = jaxdeblur.simulate("camera", "line", sensor_size=(96, 72), blur_length=16.0, seed=0)
    t0, t1 = sim.t_begin, sim.t_end
    times = np.linspace(t0, t1, 257)
    disp = sim.displacement(times) - sim.displacement(np.array([0.5 * (t0 + t1)]))
    edges = event_edge_map(sim.events, times, disp, t0, t1)
    assert edges.shape == (72, 96) and edges.dtype == np.float32
    assert edges.min() >= 0.0 and edges.max() == 1.0
    # The numpy reference: the middle half's events moved back to mid-exposure, splatted
    # bilinearly one by one, smoothed, scaled by the 95 % quantile of the positive counts.
    sl = sim.events.time_slice(t0 + 0.25 * (t1 - t0), t1 - 0.25 * (t1 - t0))
    x = sl.x - np.interp(sl.t, times, disp[:, 0])
    y = sl.y - np.interp(sl.t, times, disp[:, 1])
    counts = np.zeros((72, 96))
    for xi, yi in zip(x, y):
        ix, iy = int(np.floor(xi)), int(np.floor(yi))
        for dy in (0, 1):
            for dx in (0, 1):
                if 0 <= ix + dx < 96 and 0 <= iy + dy < 72:
                    counts[iy + dy, ix + dx] += (1 - abs(xi - ix - dx)) * (1 - abs(yi - iy - dy))
    c = scipy.ndimage.gaussian_filter(counts, 1.0)
    ref = np.minimum(c / np.quantile(c[c > 1e-6], 0.95), 1.0)
    np.testing.assert_allclose(edges, ref, atol=1e-5)
    # Warped, the events mark the sharp frame's edges better than the blurred frame's.
    def corr(img):
        g = scipy.ndimage.gaussian_gradient_magnitude(img.astype(np.float64), 1.0)[4:-4, 4:-4]
        return np.corrcoef(g.ravel(), edges[4:-4, 4:-4].ravel())[0, 1]
    assert corr(sim.sharp) > corr(sim.blurred) + 0.1, (corr(sim.sharp), corr(sim.blurred))  # measured 0.60 against 0.39
    with pytest.raises(InputError, match="fraction"):
        event_edge_map(sim.events, times, disp, t0, t1, fraction=0.0)
    with pytest.raises(InputError, match="displacements"):
        event_edge_map(sim.events, times, disp[:, :1], t0, t1)
