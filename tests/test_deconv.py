"""Non-blind deconvolution: FFT machinery, the four methods, accuracy on simulated frames.

References: scipy.signal.convolve2d (the docs/contract.md blur model), scikit-image's `wiener` (same
PSF centring), dense linear algebra for the masked least-squares solve, scipy's scalar
minimiser for the hyper-Laplacian shrinkage, and simulated ground truth. Frames are 320x240
blurred by valid-mode convolution of a larger sharp image (the border carries real content);
PSNR on the full frame. The accuracy frames' kernels are padded to one size, so each method
compiles once for them.
"""

import numpy as np
import pytest
import scipy.optimize
import scipy.signal
import skimage.color
import skimage.data
import skimage.restoration

import equinox as eqx
import jax
import jax.numpy as jnp

import jaxdeblur
from helpers import synthetic as syn
from jaxdeblur import (
    AbstractDeconvolver,
    Cho,
    ChoConfig,
    DeblurConfig,
    HyperLaplacian,
    HyperLaplacianConfig,
    InputError,
    RichardsonLucy,
    RichardsonLucyConfig,
    Wiener,
    WienerConfig,
    deconvolve,
    estimate_noise,
    psnr,
)
from jaxdeblur import _deconv
from jaxdeblur._deconv import _cho, _fft, _hyperlaplacian, _linalg, _noise, _wiener

# (scene, path, path length px): the three path shapes of `jaxdeblur.simulate`, 45-60 px long.
SCENES = (("astronaut", "circle", 60.0), ("camera", "wave", 45.0), ("brick", "spiral", 60.0))
COMMON_K = 65  # side every accuracy kernel is padded to


def luminance(name):
    a = getattr(skimage.data, name)()
    if a.ndim == 3:
        a = skimage.color.rgb2gray(a)
    return skimage.util.img_as_float(a)


@pytest.fixture(scope="module")
def frames():
    """{(scene, noise): (blurred, sharp, kernel)}, noise 0 (16-bit) and 0.01 (8-bit)."""
    out = {}
    for i, (scene, pattern, extent) in enumerate(SCENES):
        k = syn.path_kernel(pattern, extent)
        b, s = syn.blurred_frame(luminance(scene), k, offset=(100, 80))
        k = np.pad(k, (COMMON_K - k.shape[0]) // 2)  # zero padding, centred: same kernel
        out[scene, 0.0] = (syn.degrade(b, 0.0, bits=16, seed=i), s, k)
        out[scene, 0.01] = (syn.degrade(b, 0.01, bits=8, seed=i), s, k)
    return out


# --------------------------------------------------------------------------- FFT machinery
def test_fft_size_is_smallest_even_5_smooth():
    def smooth(n):
        for p in (2, 3, 5):
            while n % p == 0:
                n //= p
        return n == 1

    for n in range(1, 700):
        m = _fft.fft_size(n)
        assert m >= n and m % 2 == 0 and smooth(m)
        assert not any(smooth(j) and j % 2 == 0 for j in range(max(n, 2), m))


def test_padded_kernel_size_keeps_the_grid():
    for shape in ((240, 320), (260, 346), (1000, 1000), (31, 17)):
        for k in (1, 3, 15, 41, 47, 51, 65, 99):
            side = _fft.padded_kernel_size(shape, k)
            assert side % 2 == 1 and side >= k
            assert _fft.geometry(shape, side).latent == _fft.geometry(shape, k).latent
            assert _fft.geometry(shape, side + 2).latent != _fft.geometry(shape, k).latent


def test_geometry_has_room_for_the_kernel():
    g = _fft.geometry((240, 320), 65)
    assert g.offset == 32
    assert g.latent[0] >= 240 + 64 and g.latent[1] >= 320 + 64
    with pytest.raises(ValueError):
        _fft.geometry((10, 10), 4)


def test_blur_matches_convolve2d_on_the_frame():
    """Circular blur of the latent grid = convolve2d "same" of the latent at the frame's pixels,
    so no wrap reaches the data term. One-sided kernel: a flipped convention would fail."""
    rng = np.random.default_rng(1)
    k = syn.path_kernel("line", 8)
    geom = _fft.geometry((20, 30), k.shape[0])
    x = rng.random(geom.latent).astype(np.float32)
    got = np.asarray(_fft.crop(_fft.blur(jnp.asarray(x), _fft.psf_to_otf(k, geom.latent)), geom))
    ref = scipy.signal.convolve2d(x, k, mode="same")
    c = geom.offset
    np.testing.assert_allclose(got, ref[c : c + 20, c : c + 30], atol=2e-5)


def test_blur_adjoint_and_derivative_adjoints():
    rng = np.random.default_rng(2)
    shape = (18, 24)
    otf = _fft.psf_to_otf(syn.path_kernel("circle", 6), shape)
    x = jnp.asarray(rng.standard_normal(shape), jnp.float32)
    y = jnp.asarray(rng.standard_normal(shape), jnp.float32)
    lhs = float(jnp.sum(_fft.blur(x, otf) * y))
    assert lhs == pytest.approx(float(jnp.sum(x * _fft.blur_adjoint(y, otf))), rel=1e-4)
    powers = _fft.filter_power(shape)
    for (d, d_t), power in zip(_linalg.FIRST + _linalg.SECOND, powers):
        assert float(jnp.sum(d(x) * y)) == pytest.approx(float(jnp.sum(x * d_t(y))), rel=1e-4)
        # |F(D)|^2 from the filter's impulse response.
        delta = jnp.zeros(shape).at[0, 0].set(1.0)
        np.testing.assert_allclose(np.abs(np.fft.rfft2(np.asarray(d(delta)))) ** 2, power, atol=1e-4)


def test_periodic_fill_keeps_frame_and_is_continuous_across_wrap():
    """A smooth frame whose opposite edges differ: the fill has no jump at the circular wrap,
    only the linear blend's steps (|last - first| / (band + 1))."""
    rr, cc = np.mgrid[0:20, 0:30]
    y = (0.2 + 0.6 * (rr / 19.0) * (cc / 29.0)).astype(np.float32)
    geom = _fft.geometry(y.shape, 17)
    filled = np.asarray(_fft.periodic_fill(jnp.asarray(y), geom))
    np.testing.assert_array_equal(_fft.crop(filled, geom), y)
    for axis in (0, 1):
        band = geom.latent[axis] - y.shape[axis]
        steps = np.abs(filled - np.roll(filled, 1, axis=axis))
        allowed = max(np.abs(np.diff(y, axis=axis)).max(), 0.6 / (band + 1))
        assert steps.max() <= allowed + 1e-6


def test_wiener_core_matches_skimage_wiener():
    """The closed form with psf_to_otf equals scikit-image's `wiener` (same PSF centring) when
    given the same regulariser, on a one-sided kernel."""
    rng = np.random.default_rng(4)
    k = syn.path_kernel("line", 12)
    y = rng.random((40, 60))
    otf = _fft.psf_to_otf(k, y.shape)
    ours = np.asarray(_wiener.wiener_periodic(jnp.asarray(y, jnp.float32), otf, 0.01))
    reg = np.sqrt(np.asarray(_fft.derivative_otf(y.shape))).astype(complex)
    ref = skimage.restoration.wiener(y, k.astype(np.float64), 0.01, reg=reg, clip=False)
    np.testing.assert_allclose(ours, ref, atol=1e-4)


def test_pcg_reaches_the_dense_masked_solution():
    """Masked Wiener normal equations on a tiny grid: PCG in the Fourier domain vs numpy."""
    k = syn.path_kernel("circle", 4)
    y = np.random.default_rng(5).random((6, 8)).astype(np.float32)
    geom = _fft.geometry(y.shape, k.shape[0])
    otf = _fft.psf_to_otf(k, geom.latent)
    mask = np.asarray(_fft.frame_mask(geom)).ravel()
    lam = 0.05
    n = geom.latent[0] * geom.latent[1]
    basis = np.eye(n, dtype=np.float32).reshape(n, *geom.latent)
    basis = jnp.asarray(basis)
    kmat = np.asarray(jax.vmap(lambda e: _fft.blur(e, otf))(basis)).reshape(n, n).T
    dmat = [np.asarray(jax.vmap(d)(basis)).reshape(n, n).T for d, _ in _linalg.FIRST]
    a = kmat.T @ (mask[:, None] * kmat) + lam * sum(dm.T @ dm for dm in dmat)
    rhs = kmat.T @ (mask * np.asarray(_fft.embed(jnp.asarray(y), geom)).ravel())
    dense = np.linalg.solve(a.astype(np.float64), rhs.astype(np.float64))
    solve = eqx.filter_jit(_deconv.wiener)  # this exact grid (deconvolve would bucket the kernel)
    got = np.asarray(solve(jnp.asarray(y), jnp.asarray(k), WienerConfig(lam=lam, iterations=200)))
    np.testing.assert_allclose(got, np.clip(_fft.crop(dense.reshape(geom.latent), geom), 0, 1), atol=2e-4)


def test_shrink_matches_scalar_minimiser():
    v = np.linspace(-2.0, 2.0, 41)
    for beta in (1.0, 8.0, 181.0):
        w = np.asarray(_hyperlaplacian.shrink(jnp.asarray(v, jnp.float32), beta, 0.8))

        def cost(t, vv):
            return np.abs(t) ** 0.8 + 0.5 * beta * (t - vv) ** 2

        for vv, ww in zip(v, w):
            ref = scipy.optimize.minimize_scalar(
                cost, bounds=(min(vv, 0) - 1e-9, max(vv, 0) + 1e-9), args=(vv,), method="bounded",
                options={"xatol": 1e-9},
            ).x
            assert cost(ww, vv) <= min(cost(ref, vv), cost(0.0, vv)) + 1e-5


# ------------------------------------------------------------------------------- the API
METHOD_CONFIGS = {
    "cho": ChoConfig(lam=1e-5, sigma=0.02),
    "hyperlaplacian": HyperLaplacianConfig(lam=1e-6),
    "wiener": WienerConfig(lam=1e-6, iterations=30),
    "rl": RichardsonLucyConfig(iterations=5),
}


@pytest.mark.parametrize("method", sorted(METHOD_CONFIGS))
def test_delta_kernel_is_identity(method):
    rng = np.random.default_rng(6)
    y = rng.uniform(0.1, 0.9, (24, 32)).astype(np.float32)
    out = np.asarray(deconvolve(y, np.ones((1, 1)), method=method, config=METHOD_CONFIGS[method]))
    assert out.shape == y.shape and out.dtype == np.float32
    np.testing.assert_allclose(out, y, atol=2e-3)


def test_public_names_and_signature():
    import inspect

    for name in ("deconvolve", "ChoConfig", "HyperLaplacianConfig", "WienerConfig",
                 "RichardsonLucyConfig", "estimate_noise", "AbstractDeconvolver", "Cho",
                 "HyperLaplacian", "Wiener", "RichardsonLucy"):
        assert hasattr(jaxdeblur, name)
    params = inspect.signature(deconvolve).parameters
    assert [p for p in params if params[p].kind is inspect.Parameter.KEYWORD_ONLY] == ["method", "config", "edges", "kernel_samples"]


def test_bad_inputs():
    y = np.full((20, 20), 0.5, np.float32)
    k = np.ones((3, 3), np.float32)
    with pytest.raises(InputError, match="odd"):
        deconvolve(y, np.ones((4, 4)))
    with pytest.raises(InputError, match="non-negative"):
        deconvolve(y, -k)
    with pytest.raises(InputError, match="2-D"):
        deconvolve(y, np.ones(3))
    with pytest.raises(InputError, match="empty"):
        deconvolve(y, np.ones((0, 0)))
    with pytest.raises(InputError, match="NaN"):
        deconvolve(np.where(np.eye(20) > 0, np.nan, y), k)
    with pytest.raises(InputError, match="shape"):
        deconvolve(np.ones((4, 20, 20), np.float32), k)
    with pytest.raises(InputError, match=r"\[0, 1\]"):
        deconvolve(y * 255, k)
    with pytest.raises(InputError, match="unknown method"):
        deconvolve(y, k, method="magic")
    with pytest.raises(InputError, match="WienerConfig"):
        deconvolve(y, k, method="wiener", config=ChoConfig())
    with pytest.raises(InputError, match="ChoConfig, got Wiener"):
        deconvolve(y, k, config=WienerConfig())  # no method: the name "cho"


@pytest.mark.parametrize(
    "method, message",
    [(42, "must be a deconvolution method .* got int"), (Cho, "an instance, e.g. Cho()"),
     (ChoConfig, "an instance"), (jnp.zeros(3), "got ArrayImpl")],
)
def test_a_wrong_method_type_is_an_input_error(method, message):
    y = np.full((20, 20), 0.5, np.float32)
    with pytest.raises(InputError, match=message):
        deconvolve(y, np.ones((3, 3)), method=method)
    with pytest.raises(InputError, match=message):
        DeblurConfig(deconv=method)
    with pytest.raises(InputError, match="a config goes only with a method name"):
        deconvolve(y, np.ones((3, 3)), method=Wiener(), config=WienerConfig())
    with pytest.raises(InputError, match="unknown deconvolution method 'magic'"):
        DeblurConfig(deconv="magic")


CLASSES = {"cho": Cho, "hyperlaplacian": HyperLaplacian, "wiener": Wiener, "rl": RichardsonLucy}


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_object_and_string_forms_are_identical(frames, name):
    """`method=Cho()` and the compatibility forms (`method="cho"`, `config=ChoConfig()`) run one
    program and give the same image, bit for bit, noise-adaptive defaults and set values alike;
    `DeblurConfig` converts a name to the same object. A 48x64 crop: on 320x240 frames XLA's
    CPU reductions already differ from call to call in the last bits (up to 1.5e-4 after Cho's
    150 CG steps), whatever the form."""
    b, _, _ = frames["camera", 0.0]
    b = b[100:148, 120:184].copy()
    k = syn.path_kernel("circle", 6)
    cls = CLASSES[name]
    obj = np.asarray(deconvolve(b, k, method=cls()))
    traces = _deconv.num_traces()
    for kwargs in ({"method": name}, {"method": name, "config": cls()}):
        np.testing.assert_array_equal(np.asarray(deconvolve(b, k, **kwargs)), obj)
    if name == "cho":
        np.testing.assert_array_equal(np.asarray(deconvolve(b, k)), obj)
        np.testing.assert_array_equal(np.asarray(deconvolve(b, k, config=ChoConfig())), obj)
    assert _deconv.num_traces() == traces
    assert DeblurConfig(deconv=name).deconv == cls() and DeblurConfig(deconv=name).deconv.name == name
    assert DeblurConfig(deconv=name, deconv_config=cls()).deconv == cls()
    # The compatibility names are the classes themselves.
    assert {"cho": ChoConfig, "hyperlaplacian": HyperLaplacianConfig, "wiener": WienerConfig,
            "rl": RichardsonLucyConfig}[name] is cls
    if name == "wiener":  # set values: both forms again
        a = np.asarray(deconvolve(b, k, method=Wiener(lam=1e-3)))
        np.testing.assert_array_equal(np.asarray(deconvolve(b, k, method="wiener", config=WienerConfig(lam=1e-3))), a)


class Tikhonov(AbstractDeconvolver):
    """A user's method: the circular closed form `conj(H) Y / (|H|^2 + lam)` on the frame's own
    grid (no enlarged latent), `lam` an array so that a sweep reuses the program."""

    name = "tikhonov"
    lam: jax.Array = eqx.field(converter=lambda v: np.asarray(v, np.float32))

    def solve(self, image, kernel):
        otf = _fft.psf_to_otf(kernel, image.shape)
        spec = jnp.conj(otf) * jnp.fft.rfft2(image) / (jnp.abs(otf) ** 2 + self.lam).astype(otf.dtype)
        return jnp.clip(jnp.fft.irfft2(spec, s=image.shape), 0.0, 1.0)


class Identity(AbstractDeconvolver):
    name = "identity"

    def solve(self, image, kernel):
        return image


def test_a_user_method_subclass_works_like_the_built_in_ones():
    """A subclass needs `name` and `solve`: it runs through `deconvolve` (against
    scikit-image's `wiener` with an identity regulariser), per colour channel, through
    `deconvolve_batch` (one frames axis on its `lam`), and `DeblurConfig` keeps it."""
    from jaxdeblur import deconvolve_batch

    rng = np.random.default_rng(11)
    k = syn.path_kernel("line", 12)
    y = rng.random((40, 60)).astype(np.float32)
    before = _deconv.num_traces()
    for lam in (0.01, 0.05):
        got = np.asarray(deconvolve(y, k, method=Tikhonov(lam)))
        ref = skimage.restoration.wiener(y.astype(np.float64), k.astype(np.float64), lam,
                                         reg=np.ones((40, 31), complex), clip=False)
        np.testing.assert_allclose(got, np.clip(ref, 0, 1), atol=1e-4)
    assert _deconv.num_traces() == before + 1  # lam is an array: one program for both
    rgb = np.stack([y, y[::-1], y[:, ::-1]], -1)
    out = np.asarray(deconvolve(rgb, k, method=Tikhonov(0.01)))
    for i in range(3):
        np.testing.assert_array_equal(out[..., i], np.asarray(deconvolve(rgb[..., i].copy(), k, method=Tikhonov(0.01))))
    batch = deconvolve_batch([y, y[::-1].copy()], [k, k], method=Tikhonov(0.01), vmap=True)
    for i, frame in enumerate((y, y[::-1].copy())):
        np.testing.assert_allclose(batch[i], np.asarray(deconvolve(frame, k, method=Tikhonov(0.01))), atol=1e-6)
    y8 = (y * 255).astype(np.uint8)
    np.testing.assert_array_equal(np.asarray(deconvolve(y8, k, method=Identity())), y8 / np.float32(255))
    config = DeblurConfig(deconv=Tikhonov(0.02))
    assert isinstance(config.deconv, Tikhonov) and float(config.deconv.lam) == np.float32(0.02)
    assert config.deconv.name == "tikhonov"


def test_uint8_input_is_scaled():
    y8 = np.full((24, 24), 128, np.uint8)
    out = np.asarray(deconvolve(y8, np.ones((1, 1)), method="wiener", config=WienerConfig(lam=1e-6)))
    np.testing.assert_allclose(out, 128 / 255, atol=1e-3)


def test_estimate_noise_on_blurred_frames(frames):
    """With the kernel (spectral estimate) the noise std is read to within 10 %, 8-bit
    quantisation alone (1/255/sqrt(12)) included; without it, the wavelet estimate within 12 %
    once the noise dominates the texture."""
    b, _, k = frames["camera", 0.0]
    quant = 1 / 255 / np.sqrt(12)
    assert estimate_noise(syn.degrade(b, 0.0, bits=8), k) == pytest.approx(quant, rel=0.15)
    for sigma in (0.005, 0.01, 0.02):
        noisy = syn.degrade(b, sigma, bits=8, seed=7)
        true = np.hypot(sigma, quant)
        assert estimate_noise(noisy, k) == pytest.approx(true, rel=0.10)
        assert estimate_noise(noisy) == pytest.approx(true, rel=0.12)
    # A delta kernel leaves no frequency to read the noise at: the wavelet estimate is used.
    assert estimate_noise(b, np.ones((1, 1))) == estimate_noise(b)


def test_rules_grow_with_noise():
    for m, table in _noise.LAM_TABLES.items():
        lams = [_noise.loglinear(n, table) for n in (0.0005, 0.002, 0.005, 0.01, 0.03)]
        assert all(a <= b for a, b in zip(lams, lams[1:])), m
    assert _noise.cho_sigma(0.001) == pytest.approx(5 / 255)
    assert _noise.cho_sigma(0.03) == pytest.approx(0.06)


def test_resolve_fills_only_unset_fields():
    clean = Cho().resolve(lambda: 0.0005)
    noisy = Cho().resolve(lambda: 0.01)
    assert float(noisy.lam) > 10 * float(clean.lam)
    assert float(noisy.sigma) == pytest.approx(0.02)  # 2 x noise, above 5/255
    assert float(clean.sigma) == pytest.approx(5 / 255)

    def must_not_run():
        raise AssertionError("noise estimated although the config sets every value")

    user = Cho(lam=0.02, sigma=0.1).resolve(must_not_run)
    assert float(user.lam) == pytest.approx(0.02) and float(user.sigma) == pytest.approx(0.1)
    assert RichardsonLucy().resolve(must_not_run) == RichardsonLucy()
    part = HyperLaplacian(lam=1e-4).resolve(must_not_run)
    assert float(part.lam) == pytest.approx(1e-4)
    # Each method's rule is its own table: Wiener's and the hyper-Laplacian's lam at one noise.
    for cls, table in ((Wiener, _noise.WIENER_LAM), (HyperLaplacian, _noise.HL_LAM)):
        assert float(cls().resolve(lambda: 0.005).lam) == pytest.approx(_noise.loglinear(0.005, table))


# ------------------------------------------------------------------------------ accuracy
@pytest.fixture(scope="module")
def results(frames):
    """PSNR of each method (defaults, noise-adaptive) and of scikit-image's on every frame."""
    out = {}
    for key, (b, s, k) in frames.items():
        row = {"input": psnr(b, s)}
        for m in ("cho", "hyperlaplacian"):
            row[m] = psnr(np.asarray(deconvolve(b, k, method=m)), s)
        # scikit-image at its best over a small grid, chosen against the truth (flattering it).
        row["skimage_wiener"] = max(
            psnr(np.clip(skimage.restoration.wiener(b.astype(np.float64), k, bal), 0, 1), s)
            for bal in (1e-3, 1e-2, 1e-1)
        )
        row["skimage_rl"] = max(
            psnr(skimage.restoration.richardson_lucy(b.astype(np.float64), k, num_iter=it), s)
            for it in (10, 30)
        )
        out[key] = row
    return out


@pytest.mark.parametrize("scene", [s for s, _, _ in SCENES])
@pytest.mark.parametrize("method", ["cho", "hyperlaplacian"])
def test_accuracy_clean_and_noisy(results, scene, method):
    clean, noisy = results[scene, 0.0], results[scene, 0.01]
    assert clean[method] >= clean["input"] + 10.0, clean
    assert noisy[method] >= noisy["input"] + 7.0, noisy
    for row in (clean, noisy):
        assert row[method] >= max(row["skimage_wiener"], row["skimage_rl"]) + 2.0, row


def test_border_far_better_than_zero_padded(frames):
    """Noise-free frame: the 16-px band along the edges, where scikit-image's zero-padded
    methods ring, is restored far better by the enlarged-latent solve."""
    b, s, k = frames["camera", 0.0]
    band = np.ones(s.shape, bool)
    band[16:-16, 16:-16] = False

    def band_psnr(x):
        return 10 * np.log10(1 / np.mean((np.asarray(x, np.float64)[band] - s[band]) ** 2))

    ours = band_psnr(deconvolve(b, k, method="wiener", config=WienerConfig(lam=1e-3)))
    sk_w = max(band_psnr(np.clip(skimage.restoration.wiener(b.astype(np.float64), k, bal), 0, 1))
               for bal in (1e-3, 1e-2, 1e-1))
    sk_rl = band_psnr(skimage.restoration.richardson_lucy(b.astype(np.float64), k, num_iter=30))
    ours_rl = band_psnr(deconvolve(b, k, method="rl"))
    assert ours >= max(sk_w, sk_rl) + 5.0
    assert ours_rl >= sk_rl + 5.0


def test_one_sided_kernel_no_shift():
    """A one-sided line kernel: the right kernel restores the frame; its mirror (a flipped
    convention) leaves a shifted, ghosted result several dB worse."""
    k = syn.path_kernel("line", 20)
    b, s = syn.blurred_frame(luminance("astronaut"), k, offset=(100, 80))
    cfg = WienerConfig(lam=1e-3)
    right = psnr(np.asarray(deconvolve(b, k, method="wiener", config=cfg)), s)
    mirrored = psnr(np.asarray(deconvolve(b, k[::-1, ::-1], method="wiener", config=cfg)), s)
    assert right >= psnr(b, s) + 8.0
    assert right >= mirrored + 8.0


def test_saturation_outlier_handling():
    """Clipped highlights: the inlier/outlier model beats the same solver without it by >= 1 dB,
    in total and in the halo around the clipped pixels."""
    import scipy.ndimage as ndi

    rng = np.random.default_rng(3)
    big = luminance("astronaut") * 0.6
    yy, xx = np.mgrid[0 : big.shape[0], 0 : big.shape[1]]
    for _ in range(25):
        cy, cx = rng.uniform(60, big.shape[0] - 60), rng.uniform(60, big.shape[1] - 60)
        amp, rad = rng.uniform(4, 8), rng.uniform(2, 3.5)
        big = big + amp * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * rad**2))
    k = syn.path_kernel("spiral", 60)
    b, s = syn.blurred_frame(big, k, offset=(100, 80))
    b = syn.degrade(np.clip(b, 0, 1), 0.0, bits=8)
    s = np.clip(s, 0, 1)
    assert (b >= 1).mean() > 0.002
    with_o = np.asarray(deconvolve(b, k, config=ChoConfig()))
    without = np.asarray(deconvolve(b, k, config=ChoConfig(outliers=False)))
    assert psnr(with_o, s) >= psnr(without, s) + 1.0
    sat = b >= 1
    near = ndi.binary_dilation(sat, iterations=15) & ~ndi.binary_dilation(sat, iterations=3)

    def err(x):
        return np.mean((x[near] - s[near]) ** 2)

    assert 10 * np.log10(err(without) / err(with_o)) >= 1.0


def test_rgb_matches_per_channel_and_compiles_once(frames):
    """Colour frames: one kernel for all channels, equal to deconvolving each channel alone;
    a second same-shape frame with another kernel size (same bucket) and another lam reuses the
    compiled program."""
    rgb = skimage.util.img_as_float(skimage.data.astronaut())[100:180, 80:200]
    k = syn.path_kernel("circle", 20)
    b = np.stack([scipy.signal.convolve2d(rgb[..., i], k, "same") for i in range(3)], -1)
    b = b.astype(np.float32)
    cfg = HyperLaplacianConfig(lam=1e-4)
    out = np.asarray(deconvolve(b, k, method="hyperlaplacian", config=cfg))
    assert out.shape == b.shape
    for i in range(3):
        alone = np.asarray(deconvolve(b[..., i], k, method="hyperlaplacian", config=cfg))
        np.testing.assert_allclose(out[..., i], alone, atol=1e-5)
    before = _deconv.num_traces()
    k2 = syn.path_kernel("spiral", 22)
    assert k2.shape != k.shape
    assert _fft.padded_kernel_size(b.shape[:2], k2.shape[0]) == _fft.padded_kernel_size(
        b.shape[:2], k.shape[0]
    )
    deconvolve(b[::-1].copy(), k2, method="hyperlaplacian", config=HyperLaplacianConfig(lam=3e-4))
    assert _deconv.num_traces() == before


def test_weighted_stencil_equals_filters():
    rng = np.random.default_rng(9)
    shape = (14, 18)
    p = jnp.asarray(rng.standard_normal(shape), jnp.float32)
    maps = [jnp.asarray(rng.random(shape), jnp.float32) for _ in range(5)]
    ref = sum(d_t(w * d(p)) for (d, d_t), w in zip(_linalg.FIRST + _linalg.SECOND, maps))
    got = _linalg.apply_stencil(p, _linalg.weighted_stencil(maps))
    np.testing.assert_allclose(np.asarray(got), np.asarray(ref), atol=1e-5)
    assert len(_linalg.weighted_stencil(maps)) == 13
    # TAPS are the same filters as FIRST + SECOND.
    for (d, _), taps in zip(_linalg.FIRST + _linalg.SECOND, _linalg.TAPS):
        direct = sum(c * jnp.roll(p, (-o[0], -o[1]), axis=(0, 1)) for o, c in taps.items())
        np.testing.assert_allclose(np.asarray(d(p)), np.asarray(direct), atol=1e-6)


@pytest.fixture(scope="module")
def moving_scene():
    """A 128x96 simulated frame, its true kernel, and the events' edge map along the true path."""
    sim = jaxdeblur.simulate("camera", "circle", sensor_size=(128, 96), blur_length=16.0, seed=1)
    times = np.linspace(sim.t_begin, sim.t_end, 257)
    disp = sim.displacement(times) - sim.displacement(np.array([0.5 * (sim.t_begin + sim.t_end)]))
    return sim, jaxdeblur.event_edge_map(sim.events, times, disp, sim.t_begin, sim.t_end)


def test_edge_prior_scales_the_prior_weights(moving_scene):
    # The factor is (1 + beta)^(1 - 2E): a map of ones is lam / (1 + beta), of zeros lam (1 + beta),
    # of halves the plain prior; the same program for every map and strength.
    sim, _ = moving_scene
    shape = sim.blurred.shape

    def run(lam, beta=None, e=None):
        method = Cho(lam=lam, sigma=0.02) if beta is None else Cho(lam=lam, sigma=0.02, edge_prior=beta)
        edges = None if e is None else np.full(shape, e)
        return np.asarray(deconvolve(sim.blurred, sim.kernel, method=method, edges=edges))

    for beta in (1.0, 3.0):
        np.testing.assert_allclose(run(0.004, beta, 1.0), run(0.004 / (1 + beta)), atol=3e-5)  # measured 1.0e-5
        np.testing.assert_allclose(run(0.004, beta, 0.0), run(0.004 * (1 + beta)), atol=3e-5)  # measured 2.0e-6
    np.testing.assert_allclose(run(0.004, 2.0, 0.5), run(0.004), atol=3e-5)  # measured 2.6e-6


def test_edge_prior_sharpens_a_clean_frame_and_refuses_bad_maps(moving_scene):
    sim, edges = moving_scene
    plain = psnr(np.asarray(deconvolve(sim.blurred, sim.kernel, method=Cho(lam=0.004, sigma=0.02))), sim.sharp)
    edge = psnr(np.asarray(deconvolve(sim.blurred, sim.kernel, method=Cho(lam=0.004, sigma=0.02, edge_prior=1.0),
                                      edges=edges)), sim.sharp)
    assert edge > plain + 0.4, (plain, edge)  # measured 33.58 against 34.40 dB
    for method, bad, message in ((Wiener(), edges, "only Cho"), (Cho(), edges[:-1], "the map is"),
                                 (Cho(), edges + 1.0, r"\[0, 1\]"), (Cho(), edges * np.nan, r"\[0, 1\]")):
        with pytest.raises(InputError, match=message):
            deconvolve(sim.blurred, sim.kernel, method=method, edges=bad)


# --------------------------------------------------------------------------- flat-region prior
def _numpy_local_std(y, r):
    h, w = y.shape
    return np.array([[y[max(0, i - r):i + r + 1, max(0, j - r):j + r + 1].std() for j in range(w)] for i in range(h)])


def test_local_std_and_support_radius_match_numpy():
    y = np.random.default_rng(3).random((17, 23)).astype(np.float32) * 0.2 + 0.4
    for r in (1, 2, 5):
        got = np.asarray(_cho.local_std(jnp.asarray(y), jnp.int32(r), 6))
        np.testing.assert_allclose(got, _numpy_local_std(y, r), atol=2e-6)  # measured 4.2e-7
    # One pixel: a zero variance, read as the square root of float32 round-off.
    np.testing.assert_allclose(np.asarray(_cho.local_std(jnp.asarray(y), jnp.int32(0), 6)), 0.0, atol=5e-4)  # measured 3.0e-4
    k = np.zeros((15, 15), np.float32)
    k[7, 7:12] = 1.0  # reaches 4 px right of the centre
    k[5, 7] = 0.005  # under 1 % of the peak: not support
    assert int(_cho.support_radius(jnp.asarray(k))) == 4
    assert int(_cho.support_radius(jnp.stack([jnp.asarray(k), jnp.asarray(k.T[::-1])]))) == 4


def test_flat_prior_solve_is_the_dense_least_squares_solution():
    """Cho's Gaussian-prior solve with the flat-region term, on a tiny grid, against the dense
    normal equations of `|y - K l|^2_mask + lam w0 sum_d rho_d |D_d l|^2 + F sum_d |D_d l - D_d y|^2_Omega_d`."""
    k = syn.path_kernel("circle", 4)
    rng = np.random.default_rng(6)
    y = np.full((8, 10), 0.5, np.float32)
    y[:, 6:] = 0.5 + 0.3 * rng.random((8, 4))  # a flat left part, a textured right one
    cfg = Cho(lam=0.01, sigma=0.02, flat_prior=0.2, flat_threshold=0.02, outer_iterations=0, init_cg_iterations=400)
    geom = _fft.geometry(y.shape, k.shape[0])
    otf = _fft.psf_to_otf(k, geom.latent)
    mask = np.asarray(_fft.frame_mask(geom)).ravel()
    n = geom.latent[0] * geom.latent[1]
    basis = jnp.asarray(np.eye(n, dtype=np.float32).reshape(n, *geom.latent))
    kmat = np.asarray(jax.vmap(lambda e: _fft.blur(e, otf))(basis)).reshape(n, n).T.astype(np.float64)
    dmat = [np.asarray(jax.vmap(d)(basis)).reshape(n, n).T.astype(np.float64) for d, _ in _linalg.FIRST + _linalg.SECOND]
    rho = [1.0, 1.0] + [float(cfg.second_order_weight)] * 3
    radius = int(_cho.support_radius(jnp.asarray(k)))
    omega = np.clip(2.0 - _numpy_local_std(y, radius) / 0.02, 0, 1)
    inside = np.zeros(geom.latent)
    c = geom.offset
    inside[c:c + 8, c:c + 10] = 1.0
    om = np.zeros(geom.latent)
    om[c:c + 8, c:c + 10] = omega
    flat = [om * np.roll(inside, -1, axis=1), om * np.roll(inside, -1, axis=0)]  # dx, dy: both pixels on the frame
    y_lat = np.asarray(_fft.embed(jnp.asarray(y), geom), np.float64).ravel()
    a = kmat.T @ (mask[:, None] * kmat) + sum(0.01 * 0.1 * r * dm.T @ dm for r, dm in zip(rho, dmat))
    rhs = kmat.T @ (mask * y_lat)
    for dm, f in zip(dmat[:2], flat):
        a += 0.2 * dm.T @ (f.ravel()[:, None] * dm)
        rhs += 0.2 * dm.T @ (f.ravel() * (dm @ y_lat))
    dense = np.linalg.solve(a, rhs).reshape(geom.latent)
    got = np.asarray(eqx.filter_jit(_cho.cho)(jnp.asarray(y), jnp.asarray(k), cfg))
    np.testing.assert_allclose(got, np.clip(_fft.crop(dense, geom), 0, 1), atol=2e-4)  # measured 2.6e-5


def test_flat_prior_suppresses_ringing_where_the_frame_is_flat(moving_scene):
    """A kernel 30 % too long rings; the flat-region prior lowers the error on the truth's flat
    pixels, and costs little with the true kernel. An edge map of ones (events everywhere)
    leaves no pixel flat: the plain prior."""
    sim, _ = moving_scene
    times = np.linspace(sim.t_begin, sim.t_end, 257)
    disp = sim.displacement(times) - sim.displacement(np.array([0.5 * (sim.t_begin + sim.t_end)]))
    sharp = sim.sharp if sim.sharp.ndim == 2 else sim.sharp.mean(axis=-1)
    flat = _numpy_local_std(sharp, 3) < 0.01
    assert flat.mean() > 0.1

    def run(kernel, flat_prior=None, edges=None):
        out = np.asarray(deconvolve(sim.blurred, kernel, method=Cho(lam=0.004, sigma=0.02, flat_prior=flat_prior),
                                    edges=edges))
        return out, -10.0 * np.log10(np.mean((out[flat] - sharp[flat]) ** 2)), psnr(out, sharp)

    long_kernel = jaxdeblur.rasterise_kernel(1.3 * disp)
    plain, plain_flat, _ = run(long_kernel)
    _, with_prior_flat, _ = run(long_kernel, 0.1)
    assert with_prior_flat > plain_flat + 0.3, (plain_flat, with_prior_flat)  # measured 29.20 -> 29.83 dB
    _, _, true_plain = run(sim.kernel)
    _, _, true_prior = run(sim.kernel, 0.1)
    assert true_prior > true_plain - 0.2, (true_plain, true_prior)  # measured 33.58 -> 33.47 dB
    gated, _, _ = run(long_kernel, 0.1, np.ones(sim.blurred.shape[:2], np.float32))
    np.testing.assert_allclose(gated, plain, atol=1e-4)  # measured 1.3e-5


def test_flat_threshold_resolves_from_the_noise_only_when_the_prior_is_on():
    def must_not_run():
        raise AssertionError("noise estimated although the config sets every value it uses")

    assert Cho(lam=0.01, sigma=0.02).resolve(must_not_run).flat_threshold is None
    assert float(Cho(lam=0.01, sigma=0.02, flat_prior=0.1).resolve(lambda: 0.01).flat_threshold) == pytest.approx(0.03)
    assert float(Cho(flat_prior=0.1).resolve(lambda: 0.0).flat_threshold) == pytest.approx(5 / 255)
    set_all = Cho(lam=0.01, sigma=0.02, flat_prior=0.1, flat_threshold=0.05).resolve(must_not_run)
    assert float(set_all.flat_threshold) == pytest.approx(0.05)
    for bad, message in ((dict(flat_prior=-0.1), "flat_prior must be finite and >= 0"),
                         (dict(flat_prior=float("nan")), "flat_prior must be"),
                         (dict(flat_prior=0.1, flat_threshold=0.0), "flat_threshold must be finite and > 0")):
        with pytest.raises(InputError, match=message):
            Cho(**bad)
