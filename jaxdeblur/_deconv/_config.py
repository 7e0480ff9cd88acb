"""Converters shared by the method configs."""

import jax.numpy as jnp


def as_scalar(value):
    """A float32 0-d array (so a sweep over the value does not recompile)."""
    return jnp.asarray(value, jnp.float32)


def as_optional_scalar(value):
    """`None` (meaning: set from the frame's noise level) or a float32 0-d array."""
    return None if value is None else jnp.asarray(value, jnp.float32)
