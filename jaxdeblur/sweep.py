"""Parameter sweeps over a dataset, on a Dask cluster; the continuous parameters inside one task.

`jaxdeblur sweep --config-grid GRID.json --out-dir DIR` (or `sweep(grid, out_dir)`) evaluates
every combination of the parameter lists in GRID.json on a dataset of simulated scenes (with
ground truth) or recordings (without).

GRID.json::

    {
      "grid": {                      # required: parameter -> non-empty list of values
        "n_windows": [4, 8],         # any KernelConfig field ...
        "window_length": [1.0, 1.25],
        "sigma": [0.5, 1.0, 1.5],
        "deconv": ["cho", "wiener"]  # ... or "deconv" (cho, wiener, hyperlaplacian, rl)
      },
      "fixed": {"max_events": 4096}, # optional: KernelConfig fields set in every config
      "batch": "staged",             # optional: "staged" (default), "vmap" or "map" (see estimate_sweep)
      "dataset": {                   # required unless --recordings is given; one of:
        "simulated": {
          "images": ["camera", "astronaut"],  # scikit-image sample names or image files
          "patterns": ["circle", "wave"],     # circle, wave, spiral, line
          "blur_length": 40,                  # px over the exposure (a number or a list)
          "sensor_size": [160, 120],          # [width, height] px (default [320, 240])
          "exposure": 0.04,                   # s (default 0.04)
          "threshold": 0.2,                   # contrast threshold (default 0.2)
          "noise": false,                     # realistic sensor noise (as `simulate --noise`)
          "frame_noise": 0.0,                 # Gaussian noise on the blurred frame
          "seed": 0
        }
        # or: "recordings": {"pattern": "data/*.aedat4", "chunk_frames": 20}
      }
    }

Scenes are images x patterns x blur lengths. How the grid runs: the continuous parameters of
`KernelConfig` (`CONTINUOUS`: sigma, grid_sigma, min_improvement, ...; array fields, so a new
value does not recompile) are swept inside one task; the static ones (n_windows,
window_length -- it sets the host-side slicing --, max_events, solver, ...) are looped, one Dask
task per (scene or recording chunk, static combination); `deconv` is looped inside the task,
after the estimate it does not change (so the kernels are not estimated once per method).
Inside a task the windows are sliced once, and by default (`"batch": "staged"`) each of the
compiled core's three stages (the starts, the solves from them, the consistency pass and
curvatures: `_solve.STAGE_FIELDS` names the swept fields each reads) runs once per distinct
input, so a field no stage reads (the motion decision's, the refit's: `min_improvement`,
`max_inconsistency`, `trajectory_stiffness`) costs one solve for all its values, and a field
only the last stage reads (`consistency_tolerance`, `min_events`) one first solve. Its results
are those of separate `deblur` calls with each config (the same stages, compiled apart: equal
to the last bit on this project's CPU, docs/results_notes.md#sweeps-python-benchmarkssweeppy-sweepmd).
`"batch": "vmap"` runs every combo in ONE `jax.vmap` of `_solve.estimate_windows`; each lane
agrees with a separate call but not bit for bit (the batched program sums the IWEs in another
float order, and the solver carries that to about 0.01 px per window:
docs/calibration.md#sweeps-vmap-against-laxmap), and on a CPU it is slower than separate calls
(every lane's while loop runs until the slowest lane stops, and the consistency pass's
`lax.cond` becomes a select that runs the re-solve for every lane); `"batch": "map"` runs the
combos one after another in one program (`jax.lax.map`).

Outputs (written atomically): `out_dir/sweep.csv`, one row per config x scene (simulated: PSNR
and SSIM of the result and of the blurred input against `sim.sharp`, median relative velocity
error at the window centres, kernel NCC with the true kernel) or per config x frame
(recordings: no truth, so the motion decision, the median contrast gain, the window
inconsistency, mean speed and kernel size; no deconvolution); `out_dir/sweep_summary.csv`, one
row per config with the means.
"""

import dataclasses
import functools
import itertools
import json
import math
import pathlib
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from ._status import FrameStatus
from ._errors import InputError

#: Fields of `KernelConfig` swept by `jax.vmap` inside a task (its array fields; window_length
#: is one too, but it sets the host-side window slicing, so it is treated as static).
CONTINUOUS = ("sigma", "grid_sigma", "consistency_tolerance", "consistency_relative",
              "min_events", "min_improvement", "max_inconsistency", "trajectory_stiffness")
#: How a task runs its combos (`estimate_sweep`'s `batch`); the first is the default.
BATCHES = ("staged", "vmap", "map")
_SIMULATED_KEYS = {"images", "patterns", "blur_length", "sensor_size", "exposure", "threshold",
                   "noise", "frame_noise", "seed"}
_RECORDINGS_KEYS = {"pattern", "chunk_frames"}


# ------------------------------------------------------------------------------ the grid


@dataclasses.dataclass(frozen=True)
class Grid:
    """A validated GRID.json.

    Attributes:
        keys: the grid's parameters, in file order.
        values: parameter -> list of values.
        fixed: KernelConfig fields set in every config.
        dataset: `("simulated", options)` or `("recordings", options)`.
        source: where it came from (for messages).
    """

    keys: tuple[str, ...]
    values: dict[str, list]
    fixed: dict[str, Any]
    dataset: tuple[str, dict]
    source: str
    batch: str = "staged"

    @property
    def continuous(self) -> tuple[str, ...]:
        return tuple(k for k in self.keys if k in CONTINUOUS)

    @property
    def static(self) -> tuple[str, ...]:
        return tuple(k for k in self.keys if k not in CONTINUOUS and k != "deconv")

    @property
    def deconvs(self) -> list[str]:
        return list(self.values.get("deconv", ["cho"]))

    def static_combos(self) -> list[dict]:
        return [dict(zip(self.static, c)) for c in itertools.product(*(self.values[k] for k in self.static))]

    def continuous_combos(self) -> list[tuple[float, ...]]:
        return list(itertools.product(*(self.values[k] for k in self.continuous)))

    @property
    def n_configs(self) -> int:
        return math.prod(len(v) for v in self.values.values())


def _kernel_fields() -> dict[str, bool]:
    """KernelConfig field name -> static?"""
    from ._estimate import KernelConfig

    return {f.name: bool(f.metadata.get("static", False)) for f in dataclasses.fields(KernelConfig)}


def load_grid(grid, *, recordings: str | None = None) -> Grid:
    """Read and validate a grid: a GRID.json path or the parsed dict.

    Arguments:
        grid: path of GRID.json, or a dict of the same layout.
        recordings: a glob that replaces the file's dataset (`--recordings`).

    Raises:
        InputError: naming the file and the bad key.
    """
    from ._deconv import METHODS
    from ._estimate import KernelConfig

    if isinstance(grid, dict):
        src, data = "grid", grid
    else:
        src = str(grid)
        path = pathlib.Path(grid)
        if not path.is_file():
            raise InputError(f"{src}: no such file")
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError) as err:
            raise InputError(f"{src}: cannot read ({err})") from None
        except json.JSONDecodeError as err:
            raise InputError(f"{src}: not valid JSON ({err.msg} at line {err.lineno} column {err.colno})") from None

    def bad(msg: str) -> InputError:
        return InputError(f"{src}: {msg}")

    if not isinstance(data, dict):
        raise bad("must hold a JSON object with \"grid\" and \"dataset\"")
    unknown = set(data) - {"grid", "fixed", "dataset", "batch"}
    if unknown:
        raise bad(f"unknown top-level key(s) {sorted(unknown)}; expected grid, fixed, dataset, batch")
    batch = data.get("batch", "staged")
    if batch not in BATCHES:
        raise bad(f"\"batch\" must be one of {', '.join(BATCHES)}, got {batch!r}")
    fields = _kernel_fields()
    grid_values = data.get("grid")
    if not isinstance(grid_values, dict) or not grid_values:
        raise bad("\"grid\" must be a non-empty object of parameter -> list of values")
    values: dict[str, list] = {}
    for key, vals in grid_values.items():
        if key != "deconv" and key not in fields:
            raise bad(f"grid key {key!r} is not a KernelConfig field or \"deconv\"; known: "
                      f"deconv, {', '.join(fields)}")
        if not isinstance(vals, list) or not vals:
            raise bad(f"grid key {key!r} must be a non-empty list of values")
        if key == "deconv":
            for v in vals:
                if v not in METHODS:
                    raise bad(f"grid key 'deconv': unknown method {v!r}; choose from {sorted(METHODS)}")
        if key in CONTINUOUS:
            for v in vals:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise bad(f"grid key {key!r}: values must be finite numbers, got {v!r}")
        if len(set(map(json.dumps, vals))) != len(vals):
            raise bad(f"grid key {key!r} repeats a value")
        values[key] = list(vals)
    fixed = data.get("fixed", {})
    if not isinstance(fixed, dict):
        raise bad("\"fixed\" must be an object of KernelConfig field -> value")
    for key in fixed:
        if key not in fields:
            raise bad(f"fixed key {key!r} is not a KernelConfig field")
        if key in values:
            raise bad(f"key {key!r} is both in \"grid\" and in \"fixed\"")
    # Every static combination must make a valid config (e.g. n_windows >= 1, solver names).
    keys = tuple(values)
    for key in keys:
        if key == "deconv":
            continue
        for v in values[key]:
            try:
                KernelConfig(**fixed, **{key: v})
            except (ValueError, TypeError) as err:
                raise bad(f"grid key {key!r}: value {v!r} is not valid ({err})") from None
    try:
        KernelConfig(**fixed)
    except (ValueError, TypeError) as err:
        raise bad(f"\"fixed\": {err}") from None

    if recordings is not None:
        dataset = ("recordings", {"pattern": recordings})
    else:
        ds = data.get("dataset")
        if not isinstance(ds, dict) or len(ds) != 1 or next(iter(ds)) not in ("simulated", "recordings"):
            raise bad("\"dataset\" must be {\"simulated\": {...}} or {\"recordings\": {...}} "
                      "(or give --recordings)")
        kind, opts = next(iter(ds.items()))
        if not isinstance(opts, dict):
            raise bad(f"dataset {kind!r} must be an object")
        allowed = _SIMULATED_KEYS if kind == "simulated" else _RECORDINGS_KEYS
        unknown = set(opts) - allowed
        if unknown:
            raise bad(f"dataset {kind!r}: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
        dataset = (kind, dict(opts))
    kind, opts = dataset
    if kind == "simulated":
        opts = _check_simulated(opts, bad)
    else:
        if not isinstance(opts.get("pattern"), str):
            raise bad("dataset 'recordings' needs \"pattern\": a glob of recordings")
        cf = opts.get("chunk_frames")
        if cf is not None and (not isinstance(cf, int) or isinstance(cf, bool) or cf < 1):
            raise bad(f"dataset 'recordings': \"chunk_frames\" must be a positive integer, got {cf!r}")
    return Grid(keys, values, dict(fixed), (kind, opts), src, batch)


def _check_simulated(opts: dict, bad) -> dict:
    from ._simulate import BUILTIN_PATTERNS

    out = dict(opts)
    for key in ("images", "patterns"):
        v = out.get(key)
        if not isinstance(v, list) or not v or not all(isinstance(s, str) for s in v):
            raise bad(f"dataset 'simulated': \"{key}\" must be a non-empty list of names")
    for pat in out["patterns"]:
        if pat not in BUILTIN_PATTERNS:
            raise bad(f"dataset 'simulated': unknown pattern {pat!r}; choose from {list(BUILTIN_PATTERNS)}")
    bl = out.get("blur_length", 40.0)
    bl = bl if isinstance(bl, list) else [bl]
    if not bl or not all(isinstance(b, (int, float)) and not isinstance(b, bool) and b > 0 for b in bl):
        raise bad("dataset 'simulated': \"blur_length\" must be a positive number or a list of them")
    out["blur_length"] = [float(b) for b in bl]
    ss = out.get("sensor_size", [320, 240])
    if not (isinstance(ss, list) and len(ss) == 2 and all(isinstance(s, int) and s >= 16 for s in ss)):
        raise bad(f"dataset 'simulated': \"sensor_size\" must be [width, height], integers >= 16, got {ss!r}")
    for key, default in (("exposure", 0.04), ("threshold", 0.2), ("frame_noise", 0.0)):
        v = out.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise bad(f"dataset 'simulated': \"{key}\" must be a non-negative number, got {v!r}")
        out[key] = float(v)
    if not isinstance(out.get("noise", False), bool):
        raise bad("dataset 'simulated': \"noise\" must be true or false")
    seed = out.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise bad(f"dataset 'simulated': \"seed\" must be an integer, got {seed!r}")
    out.setdefault("noise", False)
    out["seed"] = seed
    out["sensor_size"] = list(ss)
    return out


def scenes(grid: Grid) -> list[dict]:
    """The simulated scenes: images x patterns x blur lengths, each a `simulate` spec."""
    _, o = grid.dataset
    return [
        {"image": im, "pattern": pat, "blur_length": bl, "sensor_size": tuple(o["sensor_size"]),
         "exposure": o["exposure"], "threshold": o["threshold"], "noise": o["noise"],
         "frame_noise": o["frame_noise"], "seed": o["seed"]}
        for im, pat, bl in itertools.product(o["images"], o["patterns"], o["blur_length"])
    ]


@functools.lru_cache(maxsize=8)
def _simulate_cached(spec_json: str):
    from ._simulate import simulate

    s = json.loads(spec_json)
    noise = dict(threshold_sigma=0.03, background_rate=20.0, hot_pixels=5) if s["noise"] else {}
    return simulate(s["image"], s["pattern"], sensor_size=tuple(s["sensor_size"]), exposure=s["exposure"],
                    blur_length=s["blur_length"], contrast_threshold=s["threshold"],
                    frame_noise=s["frame_noise"], seed=s["seed"], **noise)


def simulate_scene(spec: dict):
    """`simulate(...)` for a scene spec of `scenes` (cached per process)."""
    return _simulate_cached(json.dumps(spec, sort_keys=True))


# ------------------------------------------------------------------------------ the vmapped core


def _batched(windows, config, key, values, names: tuple[str, ...], batch: str = "vmap"):
    """`estimate_windows` for every row of `values` `[M, P]` (the fields `names` of `config`
    set to that row): in one `jax.vmap` (`batch="vmap"`), or one row after another inside one
    program (`jax.lax.map`, `batch="map"`)."""
    import jax

    from ._solve import estimate_windows

    def one(row):
        return estimate_windows(windows, with_values(config, names, list(row)), key)

    if batch == "map":
        return jax.lax.map(one, values)
    return jax.vmap(one)(values)


@functools.cache
def _batched_jit():
    from ._compile import jit

    return jit(_batched)


def _distinct(keys: Sequence[Any]) -> tuple[list[int], list[int]]:
    """`(firsts, index)`: the position of each distinct key's first occurrence, and for every key
    the position in `firsts` of its own."""
    seen: dict[Any, int] = {}
    firsts, index = [], []
    for i, k in enumerate(keys):
        if k not in seen:
            seen[k] = len(firsts)
            firsts.append(i)
        index.append(seen[k])
    return firsts, index


def _fingerprint(tree) -> bytes:
    """The bytes of a pytree of arrays: equal outputs of a stage give equal fingerprints."""
    import jax

    return b"".join(np.asarray(a).tobytes() for a in jax.tree_util.tree_leaves(tree))


def solve_staged(windows, config, key, names: Sequence[str],
                 combos: Sequence[Sequence[float]]) -> tuple[list, dict[str, int]]:
    """`estimate_windows(windows, with_values(config, names, c), key)` for every combo `c`, each
    of the core's three stages (`_solve.STAGE_FIELDS`) run once per distinct input: the values
    of the swept fields it reads and the output of the stage before.

    Returns:
        `(solutions, runs)`: the `WindowSolution` of each combo (combos with the same input to
        a stage share its output), and how many times each stage ran.
    """
    import jax

    from ._solve import STAGE_FIELDS, STAGES_JIT

    windows = jax.device_put(windows)  # once, not once per stage and combo
    # The previous stage's distinct outputs, and which one each combo got (none before stage 1).
    results: list[Any] = [None]
    index = [0] * len(combos)
    runs = {}
    for stage, fields in STAGE_FIELDS.items():
        read = [i for i, n in enumerate(names) if n in fields]
        prints = [_fingerprint(r) for r in results]  # once per distinct output, not per combo
        keys = [(prints[index[m]], tuple(float(c[i]) for i in read)) for m, c in enumerate(combos)]
        firsts, next_index = _distinct(keys)
        fn = STAGES_JIT[stage]
        outputs = []
        for m in firsts:
            cfg = with_values(config, [names[i] for i in read], [combos[m][i] for i in read])
            previous = results[index[m]]
            args = () if previous is None else (previous,)
            outputs.append(jax.block_until_ready(fn(windows, cfg, key, *args)))
        results, index = outputs, next_index
        runs[stage] = len(firsts)
    return [results[i] for i in index], runs


def with_values(config, names: Sequence[str], row: Sequence[float]):
    """`config` with the continuous fields `names` set to `row` (float32 arrays)."""
    import equinox as eqx
    import jax.numpy as jnp

    if not names:
        return config
    return eqx.tree_at(lambda c: tuple(getattr(c, n) for n in names), config,
                       tuple(jnp.asarray(v, jnp.float32) for v in row))


def estimate_sweep(events, t_begin: float, t_end: float, config, names: Sequence[str],
                   combos: Sequence[Sequence[float]], *, batch: str = "staged") -> tuple[list, float]:
    """`estimate_kernel(events, t_begin, t_end, config=with_values(config, names, c))` for
    every `c` in `combos`, from one slicing of the exposure.

    Arguments:
        events: event packet (t in s).
        t_begin, t_end: exposure, s.
        config: `KernelConfig` (its static fields hold for every combo).
        names: continuous fields swept (members of `CONTINUOUS`).
        combos: `[M]` tuples of their values.
        batch: `"staged"`: each stage of the core (`_solve.STAGE_FIELDS`) once per distinct
            input (the values of the swept fields it reads, the previous stage's output), the
            results those of separate calls; `"vmap"`: one batched solve of all combos;
            `"map"`: `jax.lax.map`, the combos one after another in one compiled program. On a
            CPU, vmap is the slowest (docs/calibration.md#sweeps-vmap-against-laxmap): under
            `vmap` every lane's while loop runs until the slowest lane stops, and the batched
            `lax.cond` of the consistency pass runs its re-solve branch for every lane.

    Returns:
        `(estimates, seconds)`: a `KernelEstimate` per combo, and the device-side solves' time
        (compilation included on the first call per shape).

    Raises:
        InputError: as `estimate_kernel` (`prepare_exposure` validates the exposure), or a
            `batch` not in `BATCHES`.
    """
    import jax
    import jax.numpy as jnp
    import jax.tree_util as jtu

    from ._config import core_config
    from ._estimate import finish_estimate, frame_key, prepare_exposure

    if batch not in BATCHES:
        raise InputError(f"batch must be one of {', '.join(BATCHES)}, got {batch!r}")
    exposure = prepare_exposure(events, t_begin, t_end, config)
    core = core_config(config)
    start = time.perf_counter()
    if batch == "staged":
        solutions, _ = solve_staged(exposure.windows, core, frame_key(config), names, combos)
    else:
        values = jnp.asarray(np.asarray(combos, np.float32).reshape(len(combos), len(names)))
        sol = _batched_jit()(exposure.windows, core, frame_key(config), values, tuple(names), batch)
        sol = jax.block_until_ready(sol)
        solutions = [jtu.tree_map(lambda a: a[m], sol) for m in range(len(combos))]
    seconds = time.perf_counter() - start
    out = []
    for sol_m, row in zip(solutions, combos):
        cfg = with_values(config, names, row)
        timings = dict(exposure.timings, solve=seconds / len(combos))
        out.append(finish_estimate(sol_m, exposure, cfg, timings))
    return out, seconds


# ------------------------------------------------------------------------------ tasks


@dataclasses.dataclass(frozen=True)
class Task:
    """One Dask task of a sweep: a scene (or recording chunk) and one static combination.

    Attributes:
        item: the scene spec (simulated) or `{"recording", "frames"}` (recordings).
        static: static KernelConfig values of this task.
        fixed: KernelConfig fields every config sets.
        names: continuous fields vmapped; `combos` their value tuples.
        deconvs: deconvolution methods looped (simulated only).
    """

    kind: str
    item: dict
    static: dict
    fixed: dict
    names: tuple[str, ...]
    combos: tuple[tuple[float, ...], ...]
    deconvs: tuple[str, ...]
    batch: str = "staged"


def _params(task: Task, row: Sequence[float], deconv: str | None) -> dict:
    out = dict(task.static) | dict(zip(task.names, (float(v) for v in row)))
    if deconv is not None:
        out["deconv"] = deconv
    return out


def _velocity_error(est, sim) -> float:
    truth = sim.velocity(est.window_times)
    return float(np.median(np.linalg.norm(est.velocities - truth, axis=1) / np.linalg.norm(truth, axis=1)))


def _sweep_task(task: Task) -> list[dict]:
    """The Dask task (module-level: pickled by reference, the worker's jit caches persist)."""
    from ._estimate import KernelConfig

    config = KernelConfig(**task.fixed, **task.static)
    if task.kind == "simulated":
        return _simulated_rows(task, config)
    return _recording_rows(task, config)


def _simulated_rows(task: Task, config) -> list[dict]:
    from ._deconv import deconvolve
    from ._metrics import kernel_ncc, psnr, ssim

    sim = simulate_scene(task.item)
    ests, seconds = estimate_sweep(sim.events, sim.t_begin, sim.t_end, config, task.names, task.combos,
                                   batch=task.batch)
    base = {"scene": f"{task.item['image']}/{task.item['pattern']}/{task.item['blur_length']:g}px",
            "image": task.item["image"], "pattern": task.item["pattern"],
            "blur_length": task.item["blur_length"]}
    p_in, s_in = psnr(sim.blurred, sim.sharp), ssim(sim.blurred, sim.sharp)
    rows = []
    for row, est in zip(task.combos, ests):
        common = {"status": FrameStatus.DEBLURRED if est.motion else FrameStatus.NO_MOTION, "psnr": None, "ssim": None,
                  "psnr_blurred": p_in, "ssim_blurred": s_in, "velocity_error": _velocity_error(est, sim),
                  "kernel_ncc": kernel_ncc(est.kernel, sim.kernel), "kernel_size": est.kernel.shape[0],
                  "median_gain": est.motion_evidence["median_gain"],
                  "time_estimate_s": seconds / len(task.combos), "error": ""}
        for deconv in task.deconvs:
            start = time.perf_counter()
            image = sim.blurred
            if est.motion:
                image = np.asarray(deconvolve(sim.blurred, est.kernel, method=deconv))
            rows.append(base | {"config": _config_id(_params(task, row, deconv)), **_params(task, row, deconv)}
                        | common | {"psnr": psnr(image, sim.sharp), "ssim": ssim(image, sim.sharp),
                                    "time_deconvolve_s": time.perf_counter() - start})
    return rows


@functools.lru_cache(maxsize=2)
def _recording(path: str):
    from .io import read_recording

    return read_recording(path)


def _recording_rows(task: Task, config) -> list[dict]:
    events, frames = _recording(task.item["recording"])
    lo, hi = task.item["frames"] or (0, len(frames))
    rows = []
    for i in range(lo, min(hi, len(frames))):
        t0, t1 = float(frames.exposure_begin[i]), float(frames.exposure_end[i])
        n_inside = int(np.diff(np.searchsorted(events.t, [t0, t1]))[0])
        base = {"scene": f"{pathlib.Path(task.item['recording']).name}#{i}", "recording": task.item["recording"],
                "frame": i, "events_in_exposure": n_inside}
        if n_inside == 0:
            for row in task.combos:
                p = _params(task, row, None)
                rows.append(base | {"config": _config_id(p), **p, "status": FrameStatus.TOO_FEW_EVENTS, "error": ""})
            continue
        ests, seconds = estimate_sweep(events, t0, t1, config, task.names, task.combos, batch=task.batch)
        for row, est in zip(task.combos, ests):
            p = _params(task, row, None)
            speed = np.hypot(*est.velocities.T)
            rows.append(base | {"config": _config_id(p), **p,
                                "status": FrameStatus.MOTION if est.motion else FrameStatus.NO_MOTION,
                                "median_gain": est.motion_evidence["median_gain"],
                                "inconsistency": est.motion_evidence["inconsistency"],
                                "mean_speed_px_per_s": float(speed.mean()), "kernel_size": est.kernel.shape[0],
                                "windows_solved": int(sum(n in ("successful", "max_steps_reached", "re_solved")
                                                          for n in est.result_names)),
                                "time_estimate_s": seconds / len(task.combos), "error": ""})
    return rows


def _config_id(params: dict) -> str:
    return " ".join(f"{k}={v}" for k, v in params.items())


def make_tasks(grid: Grid) -> list[Task]:
    """One task per (scene or recording chunk, static combination)."""
    kind, opts = grid.dataset
    names, combos = grid.continuous, tuple(grid.continuous_combos())
    deconvs = tuple(grid.deconvs) if "deconv" in grid.values else ("cho",)
    if kind == "simulated":
        items = scenes(grid)
    else:
        from .cluster import expand, make_units

        units = make_units(expand(opts["pattern"]), opts.get("chunk_frames"))
        items = [{"recording": u.recording, "frames": u.frames} for u in units]
    return [Task(kind, item, static, grid.fixed, names, combos, deconvs, grid.batch)
            for item in items for static in grid.static_combos()]


# ------------------------------------------------------------------------------ the sweep


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """Result of `sweep`.

    Attributes:
        rows_path: `out_dir/sweep.csv`; summary_path: `out_dir/sweep_summary.csv`.
        summary: the summary rows (one dict per config).
        failed: `(task description, error)` per task that failed after its retries.
        seconds: wall time of the cluster part, s.
    """

    rows_path: pathlib.Path
    summary_path: pathlib.Path
    summary: list[dict]
    failed: list[tuple[str, str]]
    seconds: float


def _summarise(rows: list[dict], grid: Grid, kind: str) -> list[dict]:
    by: dict[str, list[dict]] = {}
    for r in rows:
        if r.get("status") not in (None, FrameStatus.FAILED):
            by.setdefault(r["config"], []).append(r)
    metrics = (("psnr", "ssim", "psnr_blurred", "velocity_error", "kernel_ncc") if kind == "simulated"
               else ("median_gain", "kernel_size", "mean_speed_px_per_s"))
    out = []
    for cid, rs in by.items():
        s = {"config": cid, **{k: rs[0][k] for k in grid.keys if k in rs[0]}, "n": len(rs)}
        ok = FrameStatus.DEBLURRED if kind == "simulated" else FrameStatus.MOTION
        s[f"n_{ok}"] = sum(r["status"] == ok for r in rs)
        for m in metrics:
            vals = [float(r[m]) for r in rs if r.get(m) not in (None, "") and math.isfinite(float(r[m]))]
            s[f"mean_{m}"] = float(np.mean(vals)) if vals else float("nan")
        if kind == "simulated":
            s["mean_psnr_gain"] = s["mean_psnr"] - s["mean_psnr_blurred"]
        out.append(s)
    return out


def _columns(rows: list[dict]) -> list[str]:
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    return cols


def sweep(grid, out_dir, *, recordings: str | None = None, scheduler=None, n_workers: int = 2,
          retries: int = 2, progress: bool = True) -> SweepResult:
    """Run a parameter grid over a dataset on a Dask cluster (module docstring: the format).

    Arguments:
        grid: GRID.json path, the dict, or a `Grid` from `load_grid`.
        out_dir: where `sweep.csv` and `sweep_summary.csv` go.
        recordings: a glob of recordings that replaces the grid's dataset.
        scheduler: Dask scheduler address or `Client`; None starts a local cluster of
            `n_workers` processes (`jaxdeblur.cluster.connect`).
        retries: retries of a failed task before it is reported.
        progress: a progress bar over tasks.

    Raises:
        InputError: a bad grid (naming the file and key), or no recordings match.
    """
    from .cluster import connect, run_tasks, write_csv

    g = grid if isinstance(grid, Grid) else load_grid(grid, recordings=recordings)
    tasks = make_tasks(g)
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    failed: list[tuple[str, str]] = []
    with connect(scheduler, n_workers) as client:
        start = time.perf_counter()
        for i, result, error in run_tasks(client, _sweep_task, tasks, retries=retries, progress=progress,
                                          desc="sweep"):
            if error is None:
                rows.extend(result)
            else:
                t = tasks[i]
                what = t.item.get("recording", None) or f"{t.item.get('image')}/{t.item.get('pattern')}"
                failed.append((f"{what} {_config_id(t.static)}", error))
                rows.append({"scene": what, **t.static, "status": FrameStatus.FAILED, "error": error})
        seconds = time.perf_counter() - start
    kind = g.dataset[0]
    rows.sort(key=lambda r: (str(r.get("config", "")), str(r.get("scene", "")),
                             r.get("frame", -1) if isinstance(r.get("frame"), int) else -1))
    summary = _summarise(rows, g, kind)
    rows_path, summary_path = out / "sweep.csv", out / "sweep_summary.csv"
    write_csv(rows_path, rows, _columns(rows))
    write_csv(summary_path, summary, _columns(summary) if summary else ["config"])
    return SweepResult(rows_path, summary_path, summary, failed, seconds)
