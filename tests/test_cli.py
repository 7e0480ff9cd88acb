import os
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


def test_bench_checks_accuracy_and_times_each_stage(tmp_path):
    """In its own process, with an empty persistent cache: the bench's first call must compile,
    whatever this process compiled (clearing this process's caches instead would make every
    later test compile again), and its warm-cache start must load every program from the cache."""
    import json

    out = tmp_path / "bench.json"
    run = subprocess.run(
        [sys.executable, "-m", "jaxdeblur.cli", "bench", "--events", "100000", "--sensor-size", "320", "240",
         "--pattern", "circle", "--repeats", "1", "--deconv", "wiener", "--no-peers", "--json", str(out)],
        capture_output=True, text=True, env=dict(os.environ, JAXDEBLUR_CACHE_DIR=str(tmp_path / "cache")),
        timeout=600)
    assert run.returncode == 0, run.stderr
    assert "frames/s" in run.stdout and "warm s" in run.stdout
    (row,) = json.loads(out.read_text())["rows"]
    assert row["events"] == 100_000
    # the simulated truth, not a timing, is what can be asserted
    assert row["velocity_error_median"] < 0.05
    assert row["psnr_output_db"] > row["psnr_input_db"] + 5.0
    for stage in ("kernel_estimation", "deconvolution"):
        t = row[stage]
        assert t["steady_s"] > 0
        # Compile time is the first call's excess over a steady call, and the first call did
        # compile (measured: 190 s against 1.7 s steady for the estimator, 12.7 s against 0.13 s
        # for the deconvolution, on a loaded machine: about 100x).
        assert t["compile_s"] == pytest.approx(t["first_call_s"] - t["steady_s"])
        assert t["compile_s"] > 20 * t["steady_s"], t
        # the warm-cache start compiled nothing: the cache served its programs
        assert t["warm_start_s"] > 0 and t["warm_start_cache"]["misses"] == 0, t
        assert t["warm_start_cache"]["hits"] >= 1, t


def test_bench_refuses_too_few_events(capsys):
    assert main(["bench", "--events", "10"]) == 2
    assert "--events" in capsys.readouterr().err
