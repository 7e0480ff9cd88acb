import inspect
import os
import pathlib
import shutil
import tempfile
import uuid

import jax
import pytest

from jaxdeblur import enable_compilation_cache

# Strict dtype promotion: an implicit mix of dtypes in a JAX operation (int with float, real
# with complex) raises in the tests instead of promoting silently: every cast in the package is explicit.
jax.config.update("jax_numpy_dtype_promotion", "strict")

SHARED_DATA = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data(tmp_path_factory) -> pathlib.Path:
    """The two still DAVIS346 recordings: the real ones in the `shared/data` folder beside the
    checkout where it exists, else stand-ins with the same names, counts and exposures written
    for the run (`helpers/davis.py`; also with `JAXDEBLUR_TEST_STAND_INS=1`)."""
    if SHARED_DATA.is_dir() and not os.environ.get("JAXDEBLUR_TEST_STAND_INS"):
        return SHARED_DATA
    from helpers.davis import write_stand_ins

    return write_stand_ins(tmp_path_factory.mktemp("davis346"))


# One persistent compilation cache for the whole test run, in a fresh temporary folder: the two
# xdist workers, and the command-line runs they start as child processes, compile each program
# once between them (tests in different files often build the same estimator for the same
# shapes). Nothing is written to the user's cache folder. The first process of the run (the
# xdist controller, or the only process) names the folder; the workers inherit its environment;
# it removes the folder at the end. A test that needs the cache off or elsewhere sets
# `JAXDEBLUR_CACHE_DIR` for its child process.
_RUN_ID = "JAXDEBLUR_TEST_RUN_ID"


def _run_cache_dir() -> pathlib.Path:
    return pathlib.Path(tempfile.gettempdir()) / f"jaxdeblur-tests-{os.environ[_RUN_ID]}"


def pytest_configure(config):
    if not hasattr(config, "workerinput"):
        os.environ[_RUN_ID] = uuid.uuid4().hex
    os.environ["JAXDEBLUR_CACHE_DIR"] = str(_run_cache_dir())
    # The command line's exported programs are a second HLO of the estimator beside the one the
    # in-process tests compile: off for the run, on in the test that checks them.
    os.environ["JAXDEBLUR_PROGRAM_CACHE"] = "off"
    enable_compilation_cache(_run_cache_dir())


def pytest_unconfigure(config):
    if not hasattr(config, "workerinput"):  # the workers have finished
        shutil.rmtree(_run_cache_dir(), ignore_errors=True)


# Fixtures whose tests are `slow`: the real recordings, and the 4-device run in a subprocess.
SLOW_FIXTURES = {"shared_data", "sharded_run"}


# The files that take longest (compiles and subprocesses; measured with `--durations`), longest
# first: the two workers take files in collection order, so starting these first keeps one
# long file from running alone at the end.
LONGEST_FIRST = ("test_sweep.py", "test_core_api.py", "test_estimate.py", "test_pipeline.py",
                 "test_batch.py", "test_field.py", "test_demo.py", "test_deconv.py",
                 "test_aedat4_write.py", "test_joint.py", "test_cluster.py", "test_contrast.py",
                 "test_cli.py", "test_fusion.py", "test_recording.py")


def pytest_collection_modifyitems(config, items):
    """Run the longest files first (`LONGEST_FIRST`, the rest in their order; tests keep their
    order within a file). Mark `slow` every test that reads the real recordings (through any
    fixture) or starts a Python subprocess, so `pytest -m "not slow"` is the quick in-process
    run."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONGEST_FIRST)))  # stable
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
