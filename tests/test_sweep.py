"""Parameter sweeps (`jaxdeblur.sweep`, `jaxdeblur sweep`): grid validation, and a tiny
simulated grid (2 scenes x 2 sigmas, 96x72) on a 2-worker LocalCluster against separate
`deblur` calls with each config.

The references run on one of the same workers (`client.submit(deblur, ...)`), which are started
once for the module.
"""

import json
import os

import numpy as np
import pytest

from jaxdeblur import cli, cluster, sweep as sw
from jaxdeblur._errors import InputError
from jaxdeblur._estimate import KernelConfig
from jaxdeblur._metrics import kernel_ncc, psnr, ssim
from jaxdeblur.pipeline import DeblurConfig, deblur
from helpers.checks import read_rows

SIGMAS = [1.0, 1.5]
# The consistency pass off (fewer solves per point): the command line is under test here; the
# staged sweep with the pass is tested in-process below.
FIXED = {"consistency": False}
GRID = {
    "grid": {"sigma": SIGMAS, "deconv": ["wiener"]},
    "fixed": FIXED,
    "dataset": {"simulated": {"images": ["camera"], "patterns": ["circle", "wave"], "blur_length": 16,
                              "sensor_size": [96, 72], "seed": 0}},
}


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      env=cluster.worker_environment(2)) as lc, Client(lc) as c:
        yield c


@pytest.fixture(scope="module")
def swept(client, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    grid_path = out / "grid.json"
    grid_path.write_text(json.dumps(GRID))
    result = sw.sweep(grid_path, out, scheduler=client, progress=False)
    return grid_path, out, result


@pytest.fixture(scope="module")
def references(client):
    """Separate `deblur` calls, one per (scene, sigma), on the cluster's workers."""
    grid = sw.load_grid(GRID)
    jobs = []
    for spec in sw.scenes(grid):
        sim = sw.simulate_scene(spec)
        jobs += [(spec["pattern"], s, sim) for s in SIGMAS]

    # All on one worker: it compiles the per-config program once and reuses it (spread over
    # both, each would compile it, at the same time).
    worker = sorted(client.scheduler_info()["workers"])[0]
    futures = [client.submit(deblur, sim.events, sim.blurred, sim.t_begin, sim.t_end, pure=False,
                             workers=[worker],
                             config=DeblurConfig(kernel=KernelConfig(sigma=sigma, **FIXED), deconv="wiener"))
               for _, sigma, sim in jobs]
    return {(pattern, sigma): (sim, f.result()) for (pattern, sigma, sim), f in zip(jobs, futures)}


def test_sweep_matches_separate_deblur_calls(swept, references):
    _, out, result = swept
    rows = read_rows(out / "sweep.csv")
    assert len(rows) == 4 and not result.failed
    assert {(r["pattern"], float(r["sigma"])) for r in rows} == set(references)
    for r in rows:
        sim, ref = references[(r["pattern"], float(r["sigma"]))]
        assert r["status"] == ref.status == "deblurred"
        assert int(r["kernel_size"]) == ref.kernel.shape[0]
        assert float(r["psnr_blurred"]) == pytest.approx(psnr(sim.blurred, sim.sharp), abs=1e-9)
        # The staged sweep runs the stages of the core as one call does (compiled apart: equal
        # to float32 rounding; `"batch": "vmap"` differs by a few hundredths of a px per window,
        # docs/calibration.md#sweeps-vmap-against-laxmap).
        assert float(r["psnr"]) == pytest.approx(psnr(ref.image, sim.sharp), abs=1e-4)
        assert float(r["ssim"]) == pytest.approx(ssim(ref.image, sim.sharp), abs=1e-5)
        assert float(r["kernel_ncc"]) == pytest.approx(kernel_ncc(ref.kernel, sim.kernel), abs=1e-5)
        truth = sim.velocity(ref.kernel_estimate.window_times)
        err = np.median(np.linalg.norm(ref.kernel_estimate.velocities - truth, axis=1) / np.linalg.norm(truth, axis=1))
        assert float(r["velocity_error"]) == pytest.approx(err, abs=1e-5)
        assert float(r["velocity_error"]) < 0.15
        # and deblurring helped against the truth
        assert float(r["psnr"]) > float(r["psnr_blurred"]) + 2.0  # measured +3.6 to +4.9 dB


def test_summary_is_the_mean_per_config(swept):
    _, out, result = swept
    rows = read_rows(out / "sweep.csv")
    summary = read_rows(out / "sweep_summary.csv")
    assert [s["config"] for s in summary] == [f"sigma={s} deconv=wiener" for s in SIGMAS]
    for s in summary:
        mine = [r for r in rows if r["config"] == s["config"]]
        assert int(s["n"]) == 2 and int(s["n_deblurred"]) == 2
        for m in ("psnr", "ssim", "velocity_error", "kernel_ncc"):
            assert float(s[f"mean_{m}"]) == pytest.approx(np.mean([float(r[m]) for r in mine]), rel=1e-12)
    assert result.summary[0]["config"] == summary[0]["config"]


def test_cli_sweep_reuses_the_workers(swept, client, tmp_path, capsys):
    grid_path, out, _ = swept
    pids = client.run(os.getpid)  # worker address -> process id
    code = cli.main(["sweep", "--config-grid", str(grid_path), "--out-dir", str(tmp_path),
                     "--scheduler", client.scheduler.address])
    printed = capsys.readouterr().out
    assert code == 0
    assert "sigma=1.0 deconv=wiener" in printed and "psnr" in printed
    # the same compiled programs on the same inputs: the same numbers
    keys = ("config", "pattern", "status", "psnr", "ssim", "velocity_error", "kernel_ncc")
    ours = sorted(tuple(r[k] for k in keys) for r in read_rows(tmp_path / "sweep.csv"))
    assert ours == sorted(tuple(r[k] for k in keys) for r in read_rows(out / "sweep.csv"))
    # The same worker processes ran it, with their compiled programs: the estimate no longer
    # includes the compile.
    assert client.run(os.getpid) == pids and len(pids) == 2
    first = [float(r["time_estimate_s"]) for r in read_rows(out / "sweep.csv")]
    again = [float(r["time_estimate_s"]) for r in read_rows(tmp_path / "sweep.csv")]
    # (measured: 13.1 s per row with the compile, 0.14 to 0.17 s again)
    assert max(again) < 0.1 * min(first), (first, again)


def test_tasks_split_static_from_vmapped():
    grid = sw.load_grid({"grid": {"n_windows": [4, 8], "window_length": [1.0, 1.25], "sigma": [0.5, 1.0, 1.5],
                                  "min_improvement": [0.02, 0.05], "deconv": ["cho", "wiener"]},
                         "dataset": {"simulated": {"images": ["camera", "astronaut"], "patterns": ["circle", "wave"]}}})
    tasks = sw.make_tasks(grid)
    assert grid.n_configs == 2 * 2 * 3 * 2 * 2
    assert len(tasks) == 4 * 4  # scenes x (n_windows x window_length)
    assert all(t.names == ("sigma", "min_improvement") and len(t.combos) == 6 for t in tasks)
    assert all(t.deconvs == ("cho", "wiener") for t in tasks)
    assert {tuple(t.static.items()) for t in tasks} == {
        (("n_windows", n), ("window_length", w)) for n in (4, 8) for w in (1.0, 1.25)}


def test_with_values_sets_float32_fields():
    cfg = sw.with_values(KernelConfig(), ("sigma", "min_improvement"), (1.5, 0.02))
    assert float(cfg.sigma) == 1.5 and cfg.sigma.dtype == np.float32
    assert float(cfg.min_improvement) == pytest.approx(0.02)


BAD = [
    ({"grid": {"sigmaa": [1.0]}, "dataset": GRID["dataset"]}, "grid key 'sigmaa'"),
    ({"grid": {"sigma": 1.0}, "dataset": GRID["dataset"]}, "grid key 'sigma' must be a non-empty list"),
    ({"grid": {"sigma": []}, "dataset": GRID["dataset"]}, "grid key 'sigma' must be a non-empty list"),
    ({"grid": {"sigma": ["a"]}, "dataset": GRID["dataset"]}, "grid key 'sigma': values must be finite"),
    ({"grid": {"deconv": ["magic"]}, "dataset": GRID["dataset"]}, "unknown method 'magic'"),
    ({"grid": {"n_windows": [0]}, "dataset": GRID["dataset"]}, "grid key 'n_windows': value 0"),
    ({"grid": {"sigma": [1.0]}}, "\"dataset\" must be"),
    ({"grid": {"sigma": [1.0]}, "dataset": {"simulated": {"images": ["camera"], "patterns": ["zigzag"]}}},
     "unknown pattern 'zigzag'"),
    ({"grid": {"sigma": [1.0]}, "dataset": {"simulated": {"images": ["camera"], "patterns": ["circle"],
                                                          "colour": 1}}}, "unknown key(s) ['colour']"),
    ({"grid": {"sigma": [1.0]}, "fixed": {"sigma": 2.0}, "dataset": GRID["dataset"]}, "both in"),
    ({"grid": {"sigma": [1.0]}, "extra": 1, "dataset": GRID["dataset"]}, "unknown top-level key"),
    ({"grid": {"sigma": [1.0]}, "batch": "pmap", "dataset": GRID["dataset"]}, '"batch" must be'),
]


@pytest.mark.parametrize("grid,message", BAD)
def test_bad_grid_names_file_and_key(grid, message, tmp_path):
    path = tmp_path / "GRID.json"
    path.write_text(json.dumps(grid))
    with pytest.raises(InputError) as err:
        sw.load_grid(path)
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value)


def test_bad_grid_cli_exits_2(tmp_path, capsys):
    path = tmp_path / "GRID.json"
    path.write_text('{"grid": {"sigma": [1.0,]}}')  # not JSON
    assert cli.main(["sweep", "--config-grid", str(path), "--out-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err and "not valid JSON" in err
    path.write_text(json.dumps(BAD[0][0]))
    assert cli.main(["sweep", "--config-grid", str(path), "--out-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "sigmaa" in err
    assert cli.main(["sweep", "--config-grid", str(tmp_path / "missing.json"), "--out-dir", str(tmp_path)]) == 2
    assert "no such file" in capsys.readouterr().err


def test_estimate_sweep_validates_the_exposure():
    """`estimate_sweep` goes through `prepare_exposure`: a bad exposure is an `InputError`
    before anything compiles."""
    from jaxdeblur import Events

    ev = Events(np.array([1.0, 2.0]), np.array([1.0, 2.0]), np.array([0.0, 0.01]),
                np.array([1, -1]), (8, 8))
    with pytest.raises(InputError, match="t_end > t_begin"):
        sw.estimate_sweep(ev, 0.04, 0.04, KernelConfig(), ("sigma",), [(1.0,)])
    with pytest.raises(InputError, match="outside the events' time range"):
        sw.estimate_sweep(ev, 1.0, 1.04, KernelConfig(), ("sigma",), [(1.0,)])
    with pytest.raises(InputError, match="Events packet"):
        sw.estimate_sweep(np.zeros((3, 4)), 0.0, 0.04, KernelConfig(), ("sigma",), [(1.0,)])
    with pytest.raises(InputError, match="batch must be one of staged, vmap, map"):
        sw.estimate_sweep(ev, 0.0, 0.01, KernelConfig(), ("sigma",), [(1.0,)], batch="pmap")


def fields_read(stage, windows, config, key, inputs, names) -> set[str]:
    """The fields of `names` that the traced `stage` can reach its outputs from: a forward pass
    over its jaxpr, where every equation's outputs depend on all its inputs (conservative)."""
    import jax
    import jax.numpy as jnp
    from jax.extend.core import Literal

    def f(*values):
        return stage(windows, sw.with_values(config, names, values), key, *inputs)

    jaxpr = jax.make_jaxpr(f)(*(jnp.float32(getattr(config, n)) for n in names)).jaxpr
    deps = {v: {i} for i, v in enumerate(jaxpr.invars)}
    for eqn in jaxpr.eqns:
        d = set().union(*(deps.get(v, set()) for v in eqn.invars if not isinstance(v, Literal)))
        for v in eqn.outvars:
            deps[v] = d
    return {names[i] for v in jaxpr.outvars if not isinstance(v, Literal) for i in deps.get(v, ())}


@pytest.fixture(scope="module")
def tiny_exposure():
    from jaxdeblur import simulate
    from jaxdeblur._estimate import frame_key, prepare_exposure

    sim = simulate("camera", "circle", sensor_size=(96, 72), blur_length=16.0, seed=0)
    return sim, prepare_exposure(sim.events, sim.t_begin, sim.t_end, KernelConfig()).windows, frame_key(KernelConfig())


def test_stage_fields_are_the_fields_each_stage_reads(tiny_exposure):
    """`STAGE_FIELDS` against the traced stages (default config: consistency pass on)."""
    from jaxdeblur import _solve

    _, windows, key = tiny_exposure
    config = KernelConfig()
    stages = _solve.STAGES_JIT
    starts = stages["window_starts"](windows, config, key)
    first = stages["first_solves"](windows, config, key, starts)
    inputs = {"window_starts": (), "first_solves": (starts,), "finish_solves": (first,)}
    for stage, declared in _solve.STAGE_FIELDS.items():
        got = fields_read(getattr(_solve, stage), windows, config, key, inputs[stage], sw.CONTINUOUS)
        assert got == set(declared), stage
    # the three stages are the core
    whole = _solve.estimate_windows_jit(windows, config, key)
    staged = stages["finish_solves"](windows, config, key, first)
    np.testing.assert_allclose(staged.params, whole.params, rtol=0, atol=1e-5)
    assert _solve.result_names(whole.result) == _solve.result_names(staged.result)


def test_consistency_pass_re_solves_a_window_far_from_its_neighbours(tiny_exposure):
    """A first solve moved 7 px off what its neighbours predict (and ranked worst) is re-solved
    from their prediction back to the window's own solution; every other window keeps its own
    solve exactly."""
    import jax.numpy as jnp

    from jaxdeblur import _solve

    _, windows, key = tiny_exposure
    config = KernelConfig()
    stages = _solve.STAGES_JIT
    first = stages["first_solves"](windows, config, key, stages["window_starts"](windows, config, key))
    whole = stages["finish_solves"](windows, config, key, first)
    i = 3
    moved = first._replace(params=first.params.at[i].add(jnp.array([5.0, -5.0])),
                           loss=first.loss.at[i].set(0.0))
    fixed = stages["finish_solves"](windows, config, key, moved)
    names = _solve.result_names(fixed.result)
    assert names[i] == "re_solved", names
    # Two solves of one window from different starts: within twice the solver's atol (1e-2 px).
    np.testing.assert_allclose(fixed.params[i], whole.params[i], atol=0.02)  # measured 0.0052 px
    kept = [j for j, name in enumerate(names) if name in ("successful", "max_steps_reached")]
    assert len(kept) == len(names) - 1, names  # only the moved window is re-solved
    np.testing.assert_array_equal(np.asarray(fixed.params)[kept], np.asarray(first.params)[kept])


def test_window_batches_give_every_window_the_same_solve(tiny_exposure):
    """Eight windows solved three at a time (the last pass has two) or all at once (the
    default program, compiled by the stage-fields test) get the same solve, window by window:
    the first solves bit for bit, and the consistency pass's re-solves (the picks chosen once)
    within the solver's tolerance (0.01 px: a re-solve's step count can differ by one with the
    float order of the batch)."""
    from jaxdeblur import _solve

    _, windows, key = tiny_exposure
    got, whole = (_solve.estimate_windows_jit(windows, KernelConfig(window_batch=b), key) for b in (3, None))
    names = _solve.result_names(whole.result)
    assert _solve.result_names(got.result) == names
    first = np.array([n != "re_solved" for n in names])  # measured: all 8 kept their first solve
    np.testing.assert_array_equal(np.asarray(got.params)[first], np.asarray(whole.params)[first])
    np.testing.assert_array_equal(np.asarray(got.steps)[first], np.asarray(whole.steps)[first])
    np.testing.assert_allclose(got.params, whole.params, rtol=0, atol=1e-2)  # re-solves; measured: none here


def test_staged_sweep_shares_stages_and_equals_separate_calls(tiny_exposure):
    """A sigma x min_improvement x consistency_tolerance grid: the start once, a first solve per
    sigma, a finish per (sigma, tolerance); every estimate that of its own `estimate_kernel`."""
    from jaxdeblur import estimate_kernel

    sim, windows, key = tiny_exposure
    # max_inconsistency 0: the motion decision is the contrast gain (0.037 here) > min_improvement
    config = KernelConfig(max_inconsistency=0.0)
    names = ("sigma", "min_improvement", "consistency_tolerance")
    combos = [(s, m, c) for s in (1.0, 1.5) for m in (0.02, 0.3) for c in (0.5, 2.0)]
    _, runs = sw.solve_staged(windows, config, key, names, combos)
    assert runs == {"window_starts": 1, "first_solves": 2, "finish_solves": 4}
    ests, _ = sw.estimate_sweep(sim.events, sim.t_begin, sim.t_end, config, names, combos)
    for c, est in zip(combos, ests):
        ref = estimate_kernel(sim.events, sim.t_begin, sim.t_end, config=sw.with_values(config, names, c))
        # the same programs' arithmetic: equal to float32 rounding (equal bits on this CPU)
        np.testing.assert_allclose(est.window_velocities * est.window_length,
                                   ref.window_velocities * ref.window_length, rtol=0, atol=1e-4)
        assert est.motion == ref.motion and est.result_names == ref.result_names
        np.testing.assert_allclose(est.kernel, ref.kernel, rtol=0, atol=1e-6)
    assert [e.motion for e in ests] == [m == 0.02 for _, m, _ in combos]


def test_vmapped_sweep_agrees_with_the_staged_one(tiny_exposure):
    """`"vmap"` solves every combo in one batched program: the same estimates up to the float
    order of the batched sums (a few hundredths of a px per window). (`"map"`, the same combos
    one after another in one program, is checked against separate calls in benchmarks/sweep.py.)"""
    sim, _, _ = tiny_exposure
    config = KernelConfig()  # the staged sweep's programs are the stage-fields test's
    combos = [(1.0,), (1.5,)]
    staged, _ = sw.estimate_sweep(sim.events, sim.t_begin, sim.t_end, config, ("sigma",), combos)
    ests, _ = sw.estimate_sweep(sim.events, sim.t_begin, sim.t_end, config, ("sigma",), combos, batch="vmap")
    for a, b in zip(ests, staged):
        np.testing.assert_allclose(a.window_velocities * a.window_length,
                                   b.window_velocities * b.window_length, rtol=0, atol=0.05)
        assert a.motion == b.motion and a.kernel.shape == b.kernel.shape
