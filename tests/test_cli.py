import subprocess
import sys

import pytest

from jaxdeblur.cli import build_parser, main

SUBCOMMANDS = ["demo", "deblur", "kernel", "deconvolve", "simulate", "sweep", "bench"]


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_every_subcommand_has_help(command, capsys):
    with pytest.raises(SystemExit) as info:
        main([command, "--help"])
    assert info.value.code == 0
    assert f"usage: jaxdeblur {command}" in capsys.readouterr().out


def test_usage_error_exits_2_with_one_line(capsys):
    with pytest.raises(SystemExit) as info:
        main(["deblur", "--no-such-flag"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "unrecognized arguments: --no-such-flag" in err and err.count("\n") == 1


def test_contract_flags_exist():
    parser = build_parser()
    deblur = parser.parse_args(
        ["deblur", "--events", "e.h5", "--frame", "f.png", "--exposure", "10", "20", "--out", "o.png",
         "--kernel-out", "k.npy", "--report", "r.json", "--figure", "f.png", "--windows", "8",
         "--deconv", "wiener", "--method", "edi", "--time-unit", "us", "--frame-scale", "4",
         "--time-offset", "0.5", "--fuse", "1"]
    )
    assert deblur.exposure == [10.0, 20.0] and deblur.windows == 8 and deblur.frame_scale == 4.0
    assert parser.parse_args(["deblur", "--recordings", "*.aedat4", "--out-dir", "d", "--scheduler", "tcp://h:8786"]).scheduler
    assert parser.parse_args(["kernel", "--events", "e", "--exposure", "0", "1", "--out", "k.npy"]).out == "k.npy"


def test_console_script_entry_point_runs():
    out = subprocess.run([sys.executable, "-m", "jaxdeblur.cli", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip()
