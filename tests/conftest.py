import pathlib

import pytest

SHARED_DATA = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> pathlib.Path:
    """The real DAVIS346 recordings in ../shared/data (skips where a clone has no ../shared)."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real recordings not present ({SHARED_DATA} is absent in this clone)")
    return SHARED_DATA
