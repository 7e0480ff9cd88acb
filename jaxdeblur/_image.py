"""Validation of image arrays passed to the API (host-side numpy).

`as_float_image` is the one check every stage that takes a frame runs (`deconvolve`,
`deconvolve_batch`, `deblur` through `pipeline.check_frame`); each caller chooses the channel
counts, the smallest side and whether float values must lie near `[0, 1]`.
"""

from collections.abc import Sequence

import numpy as np

from ._errors import InputError


def as_float_image(
    image,
    what: str,
    *,
    channels: Sequence[int] = (1, 3, 4),
    min_side: int = 2,
    check_range: bool = True,
) -> np.ndarray:
    """A checked `[h, w]` or `[h, w, c]` float32 copy of `image`, values in `[0, 1]`.

    Accepted: any float dtype (taken as intensities in `[0, 1]`), `uint8` and `uint16` (divided by
    255 and 65535); rank 2, or rank 3 with a channel count in `channels`. Refused, each with an
    `InputError` whose message starts with `what` and a colon:

    - not convertible to an array: `"{what}: cannot be read as an array (...)"`;
    - another dtype (int, bool, ...): `"{what}: expected a float array in [0, 1] (or
      uint8/uint16), got dtype ..."`;
    - another rank or channel count: `"{what}: expected shape [h, w] or [h, w, 3], got ..."`;
    - a side below `min_side` px: `"{what}: too small (shape)"`;
    - NaN or inf: `"{what}: contains NaN or inf"`;
    - with `check_range`, float values below -0.5 or above 1.5 (a 0..255 frame passed as float;
      a little noise outside `[0, 1]` is fine): `"{what}: float values must be in [0, 1],
      found [lo, hi]"`.

    Arguments:
        image: the array (anything `np.asarray` reads).
        what: the name that starts every message, e.g. `"image"` or `"frame 3"`.
        channels: channel counts accepted for a rank-3 image.
        min_side: smallest accepted height and width, px.
        check_range: whether to refuse float values far outside `[0, 1]`.

    Returns:
        The image as float32 (a copy), the input's shape.
    """
    try:
        a = np.asarray(image)
    except Exception as e:  # e.g. a ragged list
        raise InputError(f"{what}: cannot be read as an array ({e})") from None
    if a.dtype == np.uint8 or a.dtype == np.uint16:
        a = a.astype(np.float32) / np.iinfo(a.dtype).max
    elif a.dtype.kind != "f":
        raise InputError(f"{what}: expected a float array in [0, 1] (or uint8/uint16), got dtype {a.dtype}")
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in tuple(channels)):
        raise InputError(f"{what}: expected shape [h, w] or [h, w, 3], got {a.shape}")
    if min(a.shape[:2]) < min_side:
        raise InputError(f"{what}: too small ({a.shape})")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{what}: contains NaN or inf")
    if check_range:
        lo, hi = float(a.min()), float(a.max())
        if lo < -0.5 or hi > 1.5:
            raise InputError(f"{what}: float values must be in [0, 1], found [{lo:.3g}, {hi:.3g}]")
    return a.astype(np.float32)


def luminance(img: np.ndarray) -> np.ndarray:
    """`[h, w]` luminance (scikit-image's rgb2gray weights, Rec. 709) of a `[h, w, 3]` image;
    `[h, w]` images as they are."""
    if img.ndim == 2:
        return img
    return img @ np.array([0.2125, 0.7154, 0.0721])
