import inspect
import os
import pathlib

import jax
import pytest

# Strict dtype promotion: an implicit mix of dtypes in a JAX operation (int with float, real
# with complex) raises in the tests instead of promoting silently: every cast in the package is explicit.
jax.config.update("jax_numpy_dtype_promotion", "strict")

SHARED_DATA = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> pathlib.Path:
    """The real DAVIS346 recordings in the `shared/data` folder beside the checkout (CI has it; a
    plain clone does not, and these tests then skip)."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real recordings not present ({SHARED_DATA} is absent in this clone)")
    return SHARED_DATA


# Tests run without the persistent compilation cache unless a test sets its own directory, so
# the suite writes nothing to the user's cache folder (the CLI enables it by default).
os.environ.setdefault("JAXDEBLUR_CACHE_DIR", "off")


@pytest.fixture(scope="session")
def cli_env(tmp_path_factory) -> dict:
    """Environment for command-line runs in child processes: the persistent compilation cache
    on, in one folder for the test run, so runs of the same shapes compile once between them
    (as a user's repeated runs do)."""
    return dict(os.environ, JAXDEBLUR_CACHE_DIR=str(tmp_path_factory.mktemp("jax_cache")))


# Fixtures whose tests are `slow`: the real recordings, and the 4-device run in a subprocess.
SLOW_FIXTURES = {"shared_data", "sharded_run"}


def pytest_collection_modifyitems(config, items):
    """Mark `slow` every test that reads the real recordings (through any fixture) or starts a
    Python subprocess, so `pytest -m "not slow"` is the quick in-process run."""
    for item in items:
        fn = getattr(item, "function", None)
        source = inspect.getsource(fn) if fn is not None else ""
        if SLOW_FIXTURES & set(item.fixturenames) or "subprocess." in source:
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="module")
def standard_promotion():
    """Standard (not strict) dtype promotion for one test file: the deconvolution methods mix
    float32 and complex64 arrays implicitly, which strict promotion refuses. A file opts in with
    `pytestmark = pytest.mark.usefixtures("standard_promotion")`."""
    with jax.numpy_dtype_promotion("standard"):
        yield
