"""Shared jaxtyping aliases."""

from jaxtyping import Array, ArrayLike, Bool, Float, Int, Shaped

Image = Float[Array, "h w"]
Kernel = Float[Array, "k k"]
Velocity = Float[Array, "2"]

__all__ = ["Array", "ArrayLike", "Bool", "Float", "Int", "Shaped", "Image", "Kernel", "Velocity"]


def float32_scalar(value):
    """A float32 0-d array for a continuous config field (a sweep over it does not recompile).

    Host values become numpy arrays, so that building a config (e.g. a default argument at
    import time) runs no JAX operation and leaves the backend uninitialised (a caller may still
    choose its devices, e.g. `jax_num_cpu_devices`); JAX arrays and tracers stay JAX arrays.
    """
    import jax
    import jax.numpy as jnp
    import numpy as np

    if isinstance(value, jax.Array):
        return value.astype(jnp.float32)
    return np.asarray(value, np.float32)
