"""What a deconvolution method provides: `AbstractDeconvolver`.

A method is an equinox Module holding its own settings, in the style of optimistix's solvers
(`optx.BFGS(rtol, atol)`): fields that decide the program (iteration counts, switches) are
static, continuous settings (weights, exponents) are float32 arrays, so frames and sweeps that
change only those reuse one compiled program. `deconvolve(image, kernel, method=Cho(...))` calls
`resolve` on the host, then `solve` inside `jax.jit` once per colour channel (vmapped). A new
method is a new subclass; nothing else needs editing.
"""

import abc
from collections.abc import Callable

import equinox as eqx
from jaxtyping import Array, Float


class AbstractDeconvolver(eqx.Module):
    """Base of the non-blind deconvolution methods (`Cho`, `HyperLaplacian`, `Wiener`,
    `RichardsonLucy`, or a user's own).

    A subclass provides:

    - `name`: a class variable, the method's name in reports (`"cho"`, ...).
    - `solve(image, kernel)`: the deconvolved frame of ONE channel. Traced under `jax.jit`
      (and `jax.vmap` over channels and frames), so it must be a pure JAX function of its
      arguments and the module's array fields.
    - optionally `resolve(noise)`: the method with its frame-dependent settings filled in (e.g.
      a regularisation weight left `None`), called on the host before `solve`; the default
      returns the method unchanged.
    """

    name: eqx.AbstractClassVar[str]

    @abc.abstractmethod
    def solve(self, image: Float[Array, "h w"], kernel: Float[Array, "k k"]) -> Float[Array, "h w"]:
        """Deconvolve one channel.

        Arguments:
            image: `[h, w]` float32, the blurred channel, intensities in `[0, 1]`.
            kernel: `[k, k]` float32 PSF, odd `k`, non-negative, summing to 1, in the
                convention of `docs/contract.md` (`blurred = convolve2d(sharp, kernel, "same")`,
                `K[k//2, k//2]` is zero displacement), zero-padded to the largest side the
                frame's FFT grid allows (`_fft.padded_kernel_size`).

        Returns:
            `[h, w]` float32 in `[0, 1]`: the sharp channel at mid-exposure.
        """

    def resolve(self, noise: Callable[[], float]) -> "AbstractDeconvolver":
        """This method with its noise-dependent settings set.

        Arguments:
            noise: returns the frame's noise standard deviation (intensity units, `[0, 1]`
                scale, `estimate_noise(image, kernel)`); call it at most once, and only when a
                setting needs it (it costs an FFT of the frame).

        Returns:
            A method of the same class whose `solve` needs no further host-side input.
        """
        del noise
        return self
