"""Fuzzed readers: mutated files of every format either read (into a valid result) or raise a
one-line `InputError`; never another exception, nor more memory than a bound on the file's
size, nor more than a deadline per file. The mutations are in `tests/helpers/fuzz.py`;
`benchmarks/fuzz_readers.py` runs 10,000+ cases. Below: a derandomised quick subset, then
each bug the fuzzer found as a plain regression case."""

import shutil
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from jaxdeblur import InputError, read_events, read_image
from jaxdeblur import open_recording
from tests.helpers import fuzz

DEADLINE_S = 2.0  # per file; every case here reads in well under 0.1 s


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz_seeds")
    out = {}
    for fmt in fuzz.FORMATS:
        (d / fmt).mkdir()
        out[fmt] = fuzz.seed_file(fmt, d / fmt)
        assert fuzz.run_case(fmt, out[fmt])[0] == "read"  # the seeds themselves are valid
    return out


def _ops(fmt):
    names = st.sampled_from(fuzz.BYTE_OPS + fuzz.STRUCT_OPS[fmt] * 2)
    unit = st.floats(0, 1, exclude_max=True)
    op = st.tuples(names, unit, unit, st.integers(0, 999))
    return st.lists(op, min_size=1, max_size=3)


@pytest.mark.parametrize("fmt", fuzz.FORMATS)
def test_mutated_files_read_or_raise_input_error(fmt, seeds, tmp_path_factory):
    case = tmp_path_factory.mktemp(f"fuzz_{fmt}") / f"case{seeds[fmt].suffix}"

    @settings(derandomize=True, max_examples=40, deadline=None, database=None,
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
    @given(ops=_ops(fmt))
    def check(ops):
        shutil.copy(seeds[fmt], case)
        fuzz.mutate(case, ops)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            outcome, detail, seconds, _ = fuzz.run_case(fmt, case)
        assert outcome in ("read", "InputError"), (ops, detail)
        assert outcome == "read" or detail.startswith(f"{case}: "), (ops, detail)
        assert seconds < DEADLINE_S, (ops, seconds)

    check()


# ------------------------------------------------------------------------------------------
# Regressions: the cases the fuzzer found, each as it failed before the fix


def _mutated(seeds, tmp_path, fmt, ops):
    path = tmp_path / f"case{seeds[fmt].suffix}"
    shutil.copy(seeds[fmt], path)
    fuzz.mutate(path, ops)
    return path


@pytest.mark.parametrize(
    "fmt, ops, message",
    [
        # a corrupt deflate stream inside an npz: zlib.error escaped
        ("npz_compressed", [("npz", 0.383319396547832, 0.16486371752648665, 78),
                            ("flip", 0.013007673374885287, 0.8277629198311454, 380)], r"corrupt \.npy header"),
        # a 0-d t in an npz: IndexError from the empty-file check
        ("npz_compressed", [("npz", 0.5955341403008954, 0.9943332014900896, 340)],
         r"fields x, y, t, p must be 1-D arrays of one length; x has shape \(400,\), t has \(\)"),
        # huge declared npz members: numpy allocated the declared shape (16 GiB, 16 EiB) first
        ("npz_compressed", [("npz", 0.5398309298185687, 0.6099074162239753, 164)],
         r"npz member 't' declares 17179869184 bytes of data but the file stores 145"),
        ("npz", [("npz", 0.54, 0.61, 165)], r"npz member 'time_unit' declares 18446744073709551616 bytes"),
        # a huge declared .npy image (8 GiB for a 384-byte file)
        ("npy", [("npy", 0.3870305267206726, 0.06804721429514671, 788)],
         r"the \.npy header declares 8589934592 bytes of data but the file stores 256"),
        # a flipped .npy version byte: numpy's header reader took 662 MB for an 896-byte file
        ("npy", [("flip", 0.008110421391486544, 0.059323985739747065, 558)],
         r"not a readable \.npy array \(unsupported \.npy format version \(1, 49\)\)"),
        # a corrupt .npy header dict: tokenize.TokenError escaped
        ("npy", [("insert", 0.11580059844826751, 0.3997399575017241, 801),
                 ("flip", 0.6375741081344891, 0.32403644609783755, 354)], r"corrupt \.npy header \(TokenError\)"),
        # a t_offset of a huge declared length: read whole (16 GiB) as "one number"
        ("h5_dsec", [("h5_shape", 0.9479864513098263, 0.9304457864139448, 626),
                     ("h5_dtype", 0.11114064360786735, 0.4195206703932861, 421)],
         r"t_offset must be one number, got \(2147483648,\) int64"),
        # a t_offset array: TypeError (only 0-dimensional arrays can be converted)
        ("h5_dsec", [("h5_shape", 0.9651307886119497, 0.03578055936215785, 790),
                     ("fill", 0.33679812170584567, 0.6665897137616186, 812)], r"t_offset must be one number, got \(2,\)"),
        # a compound or string events dataset: TypeError from the cast / the bisection's comparison
        ("h5_flat", [("h5_dtype", 0.022371398725433256, 0.6269643719971874, 951)], r"/ps must be numeric, got dtype \["),
        ("h5_recording", [("h5_attr", 0.84209462101656, 0.44362860166890183, 94),
                          ("h5_dtype", 0.03095428350192686, 0.21764153820011978, 945)], r"/events/p must be numeric, got dtype \|S8"),
        # a tuple-valued width attribute: TypeError from int()
        ("h5_dsec", [("h5_dtype", 0.7804835015321541, 0.705787415532297, 428)], r"cannot read as HDF5 \(int\(\) argument"),
        # a PNG header with an absurd size: cv2.error escaped, or a 50 GB allocation
        ("png", [("png", 0.4406174058310032, 0.7120464453979377, 557), ("png", 0.023008186318389967, 0.03606044102155548, 913)],
         r"the PNG header declares 52428800000 bytes of data but the file stores 656"),
    ],
)
def test_fuzzer_regressions(seeds, tmp_path, fmt, ops, message):
    path = _mutated(seeds, tmp_path, fmt, ops)
    with pytest.raises(InputError, match=message) as info:
        fuzz.read_case(fmt, path)
    assert "\n" not in str(info.value) and str(info.value).startswith(f"{path}: ")


def test_huge_declared_hdf5_events_are_refused_before_reading(tmp_path, seeds):
    import h5py

    path = tmp_path / "huge.h5"
    shutil.copy(seeds["h5_dsec"], path)
    with h5py.File(path, "a") as f:
        del f["events/t"]
        f["events"].create_dataset("t", shape=(1 << 40,), maxshape=(None,), dtype=np.int64, chunks=(1024,))
    with pytest.raises(InputError, match=r"/events/t declares 8796093022208 bytes of data but the file stores 0"):
        read_events(path)
    with h5py.File(path, "a") as f:
        f.create_group("frames").create_dataset("images", shape=(3, 1 << 20, 1 << 20), dtype=np.uint8,
                                                chunks=(1, 64, 64))
    with pytest.raises(InputError, match=r"declares \d+ bytes of data but the file stores"):
        open_recording(path)


def test_png_header_size_checked(tmp_path, seeds):
    path = _mutated(seeds, tmp_path, "png", [("png", 0.1, 0.0, 1)])  # width 2^31 for 12 rows: 2^31 * 12 * 8 bytes
    with pytest.raises(InputError, match=r"the PNG header declares 206158430208 bytes of data but the file stores 656"):
        read_image(path)


def test_decoder_panics_become_input_errors(tmp_path):
    """The aedat decoder (Rust, pyo3) raised `PanicException`, a BaseException, on a corrupt
    AEDAT4 packet (found by the benchmark on the real recordings; the tests have no AEDAT4
    writer): it passed `except Exception` and ended the process."""
    from jaxdeblur._files import wrap_errors

    class PanicException(BaseException):  # pyo3's name; not importable without a panic
        pass

    path = tmp_path / "x.aedat4"
    with pytest.raises(InputError, match=r"x\.aedat4: cannot read as AEDAT4 \(decoder panic: end byte index 2699"):
        with wrap_errors(path, "aedat4"):
            raise PanicException("end byte index 2699 is not a char boundary")
    with pytest.raises(KeyboardInterrupt):  # other BaseExceptions pass through
        with wrap_errors(path, "aedat4"):
            raise KeyboardInterrupt


@pytest.mark.parametrize(
    "fmt, ops, message",
    [
        # a rising and a falling edge at one time, inserted between the seed's exposures
        ("raw_evt2", [("raw_word", 0.24552867684475788, 0.08635618631452391, 479),
                      ("raw_word", 0.8062941273401397, 0.8319076409130133, 502)],
         r"exposure 2 on trigger channel 0 has end <= begin \(both edges at 0\.049974 s\)"),
        ("raw_evt3", [("truncate", 0.32007442792649443, 0.36655929420921873, 533),
                      ("raw_word", 0.09531643980445459, 0.8217786302717126, 520)],
         r"exposure 0 on trigger channel 0 has end <= begin \(both edges at 0\.006623 s\)"),
    ],
)
@pytest.mark.filterwarnings("ignore::jaxdeblur.UnsortedEventsWarning")  # the evt2 case's time high goes back
def test_zero_length_trigger_exposure_is_refused(seeds, tmp_path, fmt, ops, message):
    """A trigger-paired recording took a rising and a falling edge at one time as an exposure
    of zero length (`t_end == t_begin`), which an HDF5 recording refuses (`exposure end <=
    begin`) and no writer makes."""
    path = _mutated(seeds, tmp_path, fmt, ops)
    with pytest.raises(InputError, match=message) as info:
        fuzz.read_case(fmt, path)
    assert "\n" not in str(info.value) and str(info.value).startswith(f"{path}: ")


def test_header_size_in_non_ascii_digits_is_not_a_size(tmp_path):
    """`% width ¹` (byte 0xB9; headers are read as latin-1): `str.isdigit` accepts superscript digits, which `int` refuses, so the header
    parser raised a bare conversion error ("invalid literal for int()"). Such a field is now
    no size at all: the header's other fields (here `geometry`) give it."""
    from tests.helpers import prophesee

    x, y, t, p = np.array([1, 5]), np.array([2, 3]), np.array([10, 20]), np.array([1, 0])
    path = tmp_path / "case.raw"
    data = prophesee.encode_evt2(x, y, t, p, (64, 48), header_lines=["evt 2.0", "width 1", "height 48", "geometry 64x48"])
    path.write_bytes(data.replace(b"width 1", b"width \xb9"))  # latin-1 superscript one
    events = read_events(path)
    assert events.sensor_size == (64, 48) and len(events) == 2
