"""Converters shared by the method configs."""

from .._custom_types import float32_scalar


def as_scalar(value):
    """A float32 0-d array (so a sweep over the value does not recompile)."""
    return float32_scalar(value)


def as_optional_scalar(value):
    """`None` (meaning: set from the frame's noise level) or a float32 0-d array."""
    return None if value is None else float32_scalar(value)
