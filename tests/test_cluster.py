"""Many recordings on a Dask cluster (`jaxdeblur.cluster`, `deblur --recordings`).

One module-scoped LocalCluster of 2 worker processes serves every test (it takes seconds to
start, and its workers keep their compiled programs).
"""

import pathlib

import numpy as np
import pytest

from jaxdeblur import cli, cluster
from jaxdeblur._estimate import KernelConfig
from jaxdeblur.io import read_frames, read_image
from jaxdeblur.pipeline import DeblurConfig
from helpers.checks import read_rows

# One bucket for every frame (a cap), no consistency pass (fewer solves): one quick
# compile per worker. The frames are still, so the cluster plumbing is what is under test.
CONFIG = DeblurConfig(kernel=KernelConfig(max_events=512, consistency=False))
LAB = "davis346_lab_static.aedat4"  # 3 frames, a still camera


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      env=cluster.worker_environment(2)) as lc, Client(lc) as c:
        yield c


@pytest.fixture(scope="module")
def recordings(shared_data, tmp_path_factory):
    """Two symlinks to the lab recording and a truncated copy of it."""
    d = tmp_path_factory.mktemp("recs")
    (d / "a.aedat4").symlink_to(shared_data / LAB)
    (d / "b.aedat4").symlink_to(shared_data / LAB)
    (d / "c_truncated.aedat4").write_bytes((shared_data / LAB).read_bytes()[:300_000])
    return d


@pytest.fixture(scope="module")
def run_all(client, recordings, tmp_path_factory):
    out = tmp_path_factory.mktemp("out_all")
    path = cluster.deblur_recordings(str(recordings / "*.aedat4"), out, config=CONFIG, scheduler=client,
                                     progress=False)
    return out, path, cluster.last_run


def test_glob_rows_equal_frames_and_outputs_exist(run_all, shared_data):
    out, path, run = run_all
    assert path == out / "results.csv"
    rows = read_rows(path)
    frames = read_frames(shared_data / LAB)
    for stem in ("a", "b"):
        mine = [r for r in rows if pathlib.Path(r["recording"]).stem == stem]
        assert [int(r["frame"]) for r in mine] == list(range(len(frames)))
        for r in mine:
            # a still camera: no motion, the frame is written unchanged (8-bit)
            assert r["status"] == "no_motion" and r["error"] == ""
            assert r["kernel_size"] == "1" and float(r["mean_speed_px_per_s"]) == 0.0
            assert float(r["exposure_begin_s"]) == frames.exposure_begin[int(r["frame"])]
            image, _ = read_image(r["output"])
            assert pathlib.Path(r["output"]).parent == out / stem
            np.testing.assert_allclose(image, frames.images[int(r["frame"])], atol=0.5 / 255)
        assert (out / stem / "report.json").is_file()
    assert run.n_units == 3 and run.n_frames == 2 * len(frames)


def test_failed_unit_reported_and_others_complete(run_all):
    out, path, run = run_all
    failed = [r for r in read_rows(path) if r["status"] == "failed"]
    assert len(failed) == 1
    assert failed[0]["recording"].endswith("c_truncated.aedat4")
    assert "c_truncated.aedat4" in failed[0]["error"] and "truncated" in failed[0]["error"]
    assert [f[0] for f in run.failed] == [failed[0]["recording"]]
    assert not list((out / "c_truncated").glob("frame_*.png"))


def test_chunked_equals_unchunked(client, recordings, run_all, tmp_path):
    out_all, path, _ = run_all
    cluster.deblur_recordings(str(recordings / "a.aedat4"), tmp_path, config=CONFIG, scheduler=client,
                              chunk_frames=2, progress=False)
    assert cluster.last_run.n_units == 2 and not cluster.last_run.failed
    chunked = read_rows(tmp_path / "results.csv")
    whole = [r for r in read_rows(path) if pathlib.Path(r["recording"]).stem == "a"]
    assert [r["unit"] for r in chunked] == ["frames 0-1", "frames 0-1", "frames 2-2"]
    same = ("frame", "status", "events_in_exposure", "exposure_begin_s", "exposure_end_s",
            "mean_speed_px_per_s", "kernel_size", "windows_solved")
    assert [[r[k] for k in same] for r in chunked] == [[r[k] for k in same] for r in whole]
    for r, w in zip(chunked, whole):
        np.testing.assert_array_equal(read_image(r["output"])[0], read_image(w["output"])[0])
    assert sorted(p.name for p in (tmp_path / "a").glob("report*.json")) == [
        "report_frames_00000_00002.json", "report_frames_00002_00003.json"]


def test_fused_chunks_keep_only_their_frames(tmp_path, monkeypatch):
    """fuse = K > 0 with chunks: a chunk is deblurred with K frames of context on each side (in a
    scratch folder), and only its own frames and report entries are kept. The engine is replaced
    by a stand-in that writes what `deblur_recording` writes (no JAX: this checks the plumbing)."""
    import json

    from jaxdeblur import pipeline

    calls = []

    def fake(path, out_dir, *, config, fuse, progress, frames, overlap):
        calls.append((fuse, frames, overlap))
        out = pathlib.Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        lo, hi = frames[0], min(frames[1], 5)  # a 5-frame recording: the engine clips stop
        entries = []
        for i in range(lo, hi):
            (out / f"frame_{i:05d}.png").write_text(f"frame {i} fused with {lo}-{hi}")
            entries.append({"frame": i, "exposure_s": [i, i + 0.5], "events_in_exposure": 10,
                            "status": "no_motion", "output": f"frame_{i:05d}.png"})
        (out / f"report_frames_{lo:05d}_{hi:05d}.json").write_text(
            json.dumps({"frames_range": [lo, hi], "fuse": fuse, "frames": entries}))
        return entries

    monkeypatch.setattr(pipeline, "deblur_recording", fake)
    units = cluster.make_units([pathlib.Path("r.aedat4")], None, fuse=2)
    assert units == [cluster.Unit("r.aedat4", "r")]  # not chunked: fused as a whole
    unit = cluster.Unit("r.aedat4", "r", (3, 5), overlap=2)
    result = cluster.deblur_unit(unit, str(tmp_path), CONFIG, 2)
    assert calls == [(2, (1, 7), False)]  # a worker's frames one at a time
    assert [r["frame"] for r in result["rows"]] == [3, 4] and result["error"] is None
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == [
        "frame_00003.png", "frame_00004.png", "report_frames_00003_00005.json"]
    assert (tmp_path / "r" / "frame_00003.png").read_text() == "frame 3 fused with 1-5"
    rep = json.loads((tmp_path / "r" / "report_frames_00003_00005.json").read_text())
    assert rep["frames_range"] == [3, 5] and rep["fusion_context_frames"] == [1, 5]
    assert [e["frame"] for e in rep["frames"]] == [3, 4]


def test_cli_partial_failure_exits_1(client, recordings, tmp_path, monkeypatch, capsys):
    """Some units failed: exit 1 (outputs of the others written, failures listed)."""
    monkeypatch.setattr(cli, "_kernel_config", lambda args: CONFIG.kernel)
    code = cli.main(["deblur", "--recordings", str(recordings / "[ac]*.aedat4"), "--out-dir", str(tmp_path),
                     "--scheduler", client.scheduler.address])
    captured = capsys.readouterr()
    assert code == 1
    assert "c_truncated.aedat4" in captured.err and "1 of 2 units failed" in captured.err
    rows = read_rows(tmp_path / "results.csv")
    assert [r["status"] for r in rows].count("no_motion") == 3
    assert (tmp_path / "a" / "frame_00002.png").is_file()


def test_cli_all_good_exits_0(client, recordings, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cli, "_kernel_config", lambda args: CONFIG.kernel)
    code = cli.main(["deblur", "--recordings", str(recordings / "b.aedat4"), "--out-dir", str(tmp_path),
                     "--scheduler", client.scheduler.address, "--chunk-frames", "2"])
    assert code == 0
    assert "3 frames of 2 units" in capsys.readouterr().out


def test_cli_no_match_exits_2(tmp_path, capsys):
    code = cli.main(["deblur", "--recordings", str(tmp_path / "nothing*.aedat4"), "--out-dir", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "no recordings match" in err and "nothing*.aedat4" in err


def test_cli_bad_options_exit_2(tmp_path, capsys):
    for extra in (["--chunk-frames", "0"], ["--workers", "0"], ["--recording", "x.aedat4"]):
        code = cli.main(["deblur", "--recordings", "*.aedat4", "--out-dir", str(tmp_path), *extra])
        assert code == 2
        assert capsys.readouterr().err.count("\n") == 1


def test_unique_output_names():
    paths = [pathlib.Path(p) for p in ("x/r.aedat4", "y/r.aedat4", "y/s.aedat4")]
    assert cluster.output_names(paths) == ["r", "r_2", "s"]


def test_worker_environment_shares_cores(monkeypatch):
    monkeypatch.setattr(cluster.os, "sched_getaffinity", lambda pid: set(range(8)))
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    env = cluster.worker_environment(2)
    assert env["OMP_NUM_THREADS"] == "4" and "XLA_FLAGS" not in env
    env = cluster.worker_environment(8)
    assert env["OMP_NUM_THREADS"] == "1"
    assert "--xla_cpu_multi_thread_eigen=false" in env["XLA_FLAGS"]
