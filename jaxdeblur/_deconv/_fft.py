"""FFT machinery shared by the deconvolution methods.

Geometry. A frame of `h x w` px blurred by a `k x k` kernel (docs/contract.md convention: true
convolution, `K[k//2, k//2]` is zero displacement) depends on the latent image over
`(h + k - 1) x (w + k - 1)` px: the `c = k//2` px band around the frame is seen by the frame's
border pixels but lies outside it. Every method here solves for that enlarged latent image, on a
grid rounded up to an FFT-friendly size, with the frame placed at offset `(c, c)`. Pixels of the
grid outside the frame carry zero data weight: they are unknowns fixed only by the prior and by
their blur into the frame, so the circular wrap of the FFT never enters the data term (the
largest single effect on PSNR near the border: docs/algorithms.md).

Why the frame sits at offset `c`: with the kernel's centre moved to grid index `(0, 0)`, the
circular blur at latent index `(i + c, j + c)` reads latent rows `i .. i + 2c`, all inside the
grid when it has at least `h + 2c` rows, so the circular and the linear model agree on every
frame pixel.
"""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Complex, Float


def fft_size(n: int) -> int:
    """The smallest even 5-smooth integer (`2^a 3^b 5^c`, `a >= 1`) that is `>= n`.

    Even because the real FFT halves the last axis; 5-smooth because the CPU FFT is fast on
    those sizes (docs/calibration.md#fft_size-and-padded_kernel_size).
    """
    n = max(int(n), 2)
    while True:
        m = n
        for p in (2, 3, 5):
            while m % p == 0:
                m //= p
        if m == 1 and n % 2 == 0:
            return n
        n += 1


def padded_kernel_size(frame_shape: tuple[int, int], k: int) -> int:
    """The largest odd kernel side whose latent grid is the one `k` needs.

    Kernels estimated frame by frame change size. Zero-padding each (centred, so
    `K[k//2, k//2]` stays zero displacement) to this size makes the solve's shapes depend only on
    the FFT grid, which `fft_size` already rounds in steps of a few percent: frames of a
    recording whose kernels round to the same grid reuse one compiled program, at no cost in
    FFT size (a fixed 16-px kernel bucket enlarged the 346x260 grid by 9 %).
    """
    h, w = (int(n) for n in frame_shape)
    big_h, big_w = fft_size(h + k - 1), fft_size(w + k - 1)
    side = min(big_h - h, big_w - w) + 1
    return side if side % 2 == 1 else side - 1


class Geometry(NamedTuple):
    """Frame and enlarged-latent shapes (all static Python ints).

    Attributes:
        frame: `(h, w)` px, the observed frame.
        latent: `(H, W)` px, the FFT grid, `H >= h + k - 1`, `W >= w + k - 1`.
        offset: `c = k // 2` px, row and column of the frame's top-left pixel in the latent grid.
        ksize: `k`, the (padded) kernel size.
    """

    frame: tuple[int, int]
    latent: tuple[int, int]
    offset: int
    ksize: int


def geometry(frame_shape: tuple[int, int], ksize: int) -> Geometry:
    """Shapes for a `frame_shape = (h, w)` frame and a `ksize x ksize` kernel."""
    h, w = (int(s) for s in frame_shape)
    k = int(ksize)
    if k % 2 != 1:
        raise ValueError(f"kernel size must be odd, got {k}")
    return Geometry((h, w), (fft_size(h + k - 1), fft_size(w + k - 1)), k // 2, k)


def problem(
    y: Float[Array, "h w"], kernel: Float[ArrayLike, "k k"]
) -> tuple[Geometry, Complex[Array, "H W//2+1"], Float[Array, "H W"]]:
    """`(geometry, otf, frame_mask)` of deconvolving frame `y` with `kernel`, the start of
    every method."""
    geom = geometry(y.shape, kernel.shape[0])
    return geom, psf_to_otf(kernel, geom.latent), frame_mask(geom)


def psf_to_otf(
    kernel: Float[ArrayLike, "k k"], latent: tuple[int, int]
) -> Complex[Array, "H W//2+1"]:
    """Real-FFT transfer function of `kernel` on a `latent` grid, centre moved to `(0, 0)`.

    Multiplying `rfft2(x)` by it is the circular convolution `sum_uv K[u, v] x[i - u + c,
    j - v + c]`, i.e. `scipy.signal.convolve2d(x, K, "same")` away from the wrap.
    """
    kernel = jnp.asarray(kernel, jnp.float32)
    k = kernel.shape[0]
    c = k // 2
    padded = jnp.zeros(latent, jnp.float32).at[:k, :k].set(kernel)
    padded = jnp.roll(padded, (-c, -c), axis=(0, 1))
    return jnp.fft.rfft2(padded)


# The Fourier-domain constants below depend on the (static) grid shape only. They are built
# with numpy at trace time and enter the program as literals: built with jnp inside the jitted
# function, XLA constant-folded them instead, which took seconds on a 1 MP grid.


@functools.lru_cache(maxsize=32)
def _sin2(latent: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """`sin^2(pi f)` along rows `[H, 1]` and half-spectrum columns `[1, W//2+1]` (float64)."""
    fy = np.fft.fftfreq(latent[0])[:, None]
    fx = np.fft.rfftfreq(latent[1])[None, :]
    return np.sin(np.pi * fy) ** 2, np.sin(np.pi * fx) ** 2


def derivative_otf(latent: tuple[int, int]) -> Float[Array, "H W//2+1"]:
    """`|F(dx)|^2 + |F(dy)|^2` of the forward differences on the `latent` grid (circular)."""
    sy, sx = _sin2(tuple(latent))
    return jnp.asarray((4.0 * sx + 4.0 * sy).astype(np.float32))


def filter_power(latent: tuple[int, int]) -> tuple[Float[Array, "H W//2+1"], ...]:
    """`|F(D)|^2` of dx, dy, dxx, dyy, dxy (the `_linalg.FIRST + SECOND` order)."""
    sy, sx = _sin2(tuple(latent))
    shape = (latent[0], latent[1] // 2 + 1)
    out = (4.0 * sx, 4.0 * sy, 16.0 * sx**2, 16.0 * sy**2, 16.0 * sx * sy)
    return tuple(jnp.asarray(np.broadcast_to(p, shape).astype(np.float32)) for p in out)


def blur(x: Float[Array, "H W"], otf: Complex[Array, "H W//2+1"]) -> Float[Array, "H W"]:
    """Circular convolution of the latent grid with the kernel whose OTF is `otf`."""
    return jnp.fft.irfft2(jnp.fft.rfft2(x) * otf, s=x.shape)


def blur_adjoint(r: Float[Array, "H W"], otf: Complex[Array, "H W//2+1"]) -> Float[Array, "H W"]:
    """Adjoint of `blur` (circular correlation with the kernel)."""
    return jnp.fft.irfft2(jnp.fft.rfft2(r) * jnp.conj(otf), s=r.shape)


def embed(y: Float[Array, "h w"], geom: Geometry) -> Float[Array, "H W"]:
    """The frame placed at `(c, c)` in a zero latent grid."""
    c = geom.offset
    h, w = geom.frame
    return jnp.zeros(geom.latent, y.dtype).at[c : c + h, c : c + w].set(y)


def crop(x: Float[Array, "H W"], geom: Geometry) -> Float[Array, "h w"]:
    """The frame's pixels of a latent-grid array."""
    c = geom.offset
    h, w = geom.frame
    return x[c : c + h, c : c + w]


def frame_mask(geom: Geometry) -> Float[Array, "H W"]:
    """1 on the frame's pixels of the latent grid, 0 on the unknown band.

    Built from row and column index comparisons rather than by embedding ones: XLA then keeps
    it as a cheap fused computation instead of constant-folding a full-size array at compile
    time (which took over a second on a 1000x1000 frame and printed a slow-folding alarm).
    """
    c = geom.offset
    h, w = geom.frame
    rows = jax.lax.broadcasted_iota(jnp.int32, geom.latent, 0)
    cols = jax.lax.broadcasted_iota(jnp.int32, geom.latent, 1)
    inside = (rows >= c) & (rows < c + h) & (cols >= c) & (cols < c + w)
    return inside.astype(jnp.float32)


def periodic_fill(y: Float[Array, "h w"], geom: Geometry) -> Float[Array, "H W"]:
    """The frame extended over the whole latent grid, smooth across the circular wrap.

    Rows and then columns of the band outside the frame blend linearly from the frame's last
    row (column) to its first, so the filled grid has no jump where the FFT wraps. Only a
    starting point for the unknown band (its data weight stays 0); a good one saves iterations.
    """
    c = geom.offset
    h, w = geom.frame
    big_h, big_w = geom.latent

    def extend(a, n_out, axis):
        n = a.shape[axis]
        band = n_out - n
        t = (jnp.arange(1, band + 1, dtype=jnp.float32) / (band + 1)).reshape(
            (-1, 1) if axis == 0 else (1, -1)
        )
        last = jnp.take(a, jnp.array([n - 1]), axis=axis)
        first = jnp.take(a, jnp.array([0]), axis=axis)
        return jnp.concatenate([a, (1 - t) * last + t * first], axis=axis)

    filled = extend(extend(y, big_h, 0), big_w, 1)
    # The frame starts at (c, c): rotate the band so that c of its rows precede the frame.
    return jnp.roll(filled, (c, c), axis=(0, 1))
