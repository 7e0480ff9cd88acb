import os
import pathlib

import pytest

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
