"""Bad input through the command line: exit code 2, one line naming the file, nothing written."""

import numpy as np
import pytest

from jaxdeblur import Events, write_events
from jaxdeblur.cli import main


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli_inputs")
    rng = np.random.default_rng(0)
    n = 2000
    ev = Events(rng.integers(0, 32, n), rng.integers(0, 24, n), np.sort(rng.uniform(1.0, 2.0, n)),
                rng.integers(0, 2, n), sensor_size=(32, 24))
    write_events(d / "ev.npz", ev)
    (d / "bad.txt").write_text("0.1 1 2 1\n0.2 3 4\n")
    (d / "ev.xyz").write_text("nothing")
    (d / "trunc.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 20)
    return d


def run(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err
    return code, err


@pytest.mark.parametrize(
    "argv, where, message",
    [
        (["kernel", "--events", "{d}/missing.npz", "--exposure", "1", "2", "--out", "{d}/k.npy"],
         "missing.npz", "no such file"),
        (["kernel", "--events", "{d}/ev.xyz", "--exposure", "1", "2", "--out", "{d}/k.npy"],
         "ev.xyz", "unknown"),
        (["kernel", "--events", "{d}/bad.txt", "--exposure", "0", "1", "--out", "{d}/k.npy"],
         "bad.txt", "line 2"),
        (["kernel", "--events", "{d}/trunc.h5", "--exposure", "0", "1", "--out", "{d}/k.npy"],
         "trunc.h5", "cannot read"),
        (["kernel", "--events", "{d}/ev.npz", "--exposure", "2", "1", "--out", "{d}/k.npy"],
         "--exposure", "must be after"),
        (["kernel", "--events", "{d}/ev.npz", "--out", "{d}/k.npy"], "kernel", "missing required option(s) --exposure"),
        (["deconvolve", "--frame", "{d}/missing.png", "--kernel", "{d}/k.npy", "--out", "{d}/o.png"],
         "missing.png", "no such file"),
    ],
)
def test_bad_input_exits_2_with_one_line_naming_the_file(files, capsys, argv, where, message):
    argv = [a.format(d=files) for a in argv]
    code, err = run(capsys, argv)
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert where in err and message in err.lower()
    assert not (files / "k.npy").exists() and not (files / "o.png").exists()
