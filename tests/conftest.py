import os
import pathlib

import jax
import pytest

# Strict dtype promotion: an implicit mix of dtypes (float64 numpy into float32 JAX, int with
# float) raises in the tests instead of silently promoting, so every cast in the package is explicit.
jax.config.update("jax_numpy_dtype_promotion", "strict")

SHARED_DATA = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> pathlib.Path:
    """The real DAVIS346 recordings in ../shared/data (skips where a clone has no ../shared)."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real recordings not present ({SHARED_DATA} is absent in this clone)")
    return SHARED_DATA


# Tests run without the persistent compilation cache unless a test sets its own directory, so
# the suite writes nothing to the user's cache folder (the CLI enables it by default).
os.environ.setdefault("JAXDEBLUR_CACHE_DIR", "off")
