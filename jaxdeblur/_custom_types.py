"""Shared jaxtyping aliases."""

from jaxtyping import Array, ArrayLike, Bool, Float, Int, Shaped

Image = Float[Array, "h w"]
Kernel = Float[Array, "k k"]
Velocity = Float[Array, "2"]

__all__ = ["Array", "ArrayLike", "Bool", "Float", "Int", "Shaped", "Image", "Kernel", "Velocity"]
