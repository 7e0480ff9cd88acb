"""Compilation: the project's XLA compiler options (one place) and JAX's persistent cache.

`jit(fn)` is `equinox.filter_jit(fn, compiler_options=compiler_options())` with the options
decided at the first call, not at import: choosing them asks JAX for its default backend, and
importing jaxdeblur must not start a backend (a caller may still pick its devices). On CPU the
options are `CPU_COMPILER_OPTIONS`; on any other backend none (they are XLA:CPU flags), so the
same code runs unchanged on a GPU.

`enable_compilation_cache()` points JAX's persistent compilation cache at a directory in the
user's cache folder, so a second process reuses the compiled programs of the first instead of
compiling them again (20 to 60 s per program on a CPU).

`program_cache(path)` also keeps the traced programs of the functions jitted with
`jit(..., out_structure=...)` (the estimator's core) as `jax.export` artifacts in `path`, so a
later process skips tracing them too (seconds of Python per program, which the compilation
cache does not save). The command line uses both; the key of an artifact includes the package's
source, so a changed package never runs an old program.

`forget_programs()` drops what this process holds in memory, so that the next call starts as a
new process would (`jaxdeblur bench`'s warm-cache start); `persistent_cache_events()` counts
what the persistent cache served and what it did not hold.
"""

import contextlib
import functools
import hashlib
import os
import pathlib
import weakref
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax

# XLA:CPU compile options of the jitted entry points. jaxlib 0.10's CPU backend hands reductions
# to YNNPACK fusions that materialise every fused operand (each shifted slice of the smoothing,
# each broadcast tap) as a full array, which slows the vmapped objective several times over
# (docs/calibration.md#xla-cpu-compiler-options). An empty
# list of YNN fusion types turns them off for our programs only (a per-compile option, not a
# process-wide flag).
CPU_COMPILER_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": ""}

CACHE_ENV = "JAXDEBLUR_CACHE_DIR"
PROGRAM_CACHE_ENV = "JAXDEBLUR_PROGRAM_CACHE"  # "off": the command line keeps no traced programs


def compiler_options() -> dict[str, Any]:
    """The compiler options for JAX's default backend: a copy of `CPU_COMPILER_OPTIONS` on CPU,
    `{}` elsewhere. It initialises the backend: call it when compiling, not at import.

    Pass them to your own `jax.jit(..., compiler_options=compiler_options())` when you compose
    the jaxdeblur core under your own transformations on a CPU (without them the results are the
    same, the contrast objective up to 10 to 30 times slower)."""
    return dict(CPU_COMPILER_OPTIONS) if jax.default_backend() == "cpu" else {}


class _LazyJit:
    """`eqx.filter_jit(fn, compiler_options=compiler_options(), **kwargs)`, built at first call;
    inside `program_cache`, functions given an `out_structure` run their exported program."""

    def __init__(self, fn: Callable, kwargs: dict[str, Any], out_structure: Callable[[], Any] | None = None):
        self._fn = fn
        self._kwargs = kwargs
        self._out_structure = out_structure
        self._jitted = None
        self._exported: dict[str, Callable] = {}  # artifact key -> jitted call of the program
        functools.update_wrapper(self, fn)
        _INSTANCES.add(self)

    def _compiled(self):
        if self._jitted is None:
            options = compiler_options()
            self._jitted = eqx.filter_jit(
                self._fn, compiler_options=options or None, **self._kwargs
            )
        return self._jitted

    @property
    def built(self) -> bool:
        """Whether the jitted function exists (it is built, with its options, at the first call)."""
        return self._jitted is not None

    def __call__(self, *args, **kwargs):
        if _PROGRAM_DIR is not None and self._out_structure is not None and not kwargs:
            return self._call_exported(args)
        return self._compiled()(*args, **kwargs)

    def lower(self, *args, **kwargs):
        """`equinox.filter_jit(...).lower` of the wrapped function."""
        return self._compiled().lower(*args, **kwargs)

    def _call_exported(self, args: tuple):
        """`fn(*args)` through its `jax.export` artifact in `_PROGRAM_DIR` (made on a miss): the
        arrays of `args` are the program's inputs, everything else is part of its key."""
        dynamic, static = eqx.partition(args, eqx.is_array)
        leaves, in_tree = jax.tree.flatten(dynamic)
        avals = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves]
        key = hashlib.sha256(repr((self._fn.__module__, self._fn.__qualname__, str(in_tree), repr(static),
                                   [(a.shape, str(a.dtype)) for a in avals], jax.__version__,
                                   jax.default_backend(), _source_digest())).encode()).hexdigest()[:40]
        call = self._exported.get(key)
        if call is None:
            path = _PROGRAM_DIR / f"{self._fn.__name__}-{key}.jaxexport"
            try:
                exported = jax.export.deserialize(bytearray(path.read_bytes()))
            except Exception:  # missing, or unreadable (a cache is best effort): trace it again
                def flat(*xs):
                    out = self._fn(*eqx.combine(jax.tree.unflatten(in_tree, xs), static))
                    return tuple(jax.tree.leaves(out))

                exported = jax.export.export(jax.jit(flat))(*avals)
                tmp = path.with_suffix(f".tmp{os.getpid()}")
                try:
                    tmp.write_bytes(exported.serialize())
                    os.replace(tmp, path)  # atomic: a concurrent reader never sees half a file
                except OSError:  # a read-only or full cache: run it without keeping it
                    tmp.unlink(missing_ok=True)
            call = jax.jit(exported.call, compiler_options=compiler_options() or None)
            self._exported[key] = call
        return jax.tree.unflatten(jax.tree.structure(self._out_structure()), call(*leaves))


_INSTANCES: "weakref.WeakSet[_LazyJit]" = weakref.WeakSet()


def forget_programs() -> None:
    """Drop every traced and compiled program this process holds in memory (`jax.clear_caches`
    and the loaded exported programs): the next call of each jitted function starts as a new
    process would, from the persistent caches when they are on (`jaxdeblur bench`'s warm-cache
    start)."""
    jax.clear_caches()
    for instance in list(_INSTANCES):
        instance._jitted = None
        instance._exported.clear()


@contextlib.contextmanager
def persistent_cache_events():
    """Count, within the block, the programs the persistent compilation cache served (`"hits"`)
    and those it did not hold and were compiled (`"misses"`): yields the dict of both."""
    counts = {"hits": 0, "misses": 0}
    names = {"/jax/compilation_cache/cache_hits": "hits", "/jax/compilation_cache/cache_misses": "misses"}

    def listener(event: str, **_):
        if event in names:
            counts[names[event]] += 1

    jax.monitoring.register_event_listener(listener)
    try:
        yield counts
    finally:
        jax.monitoring.unregister_event_listener(listener)


def persistent_cache_on() -> bool:
    """Whether JAX's persistent compilation cache is on in this process."""
    return bool(jax.config.jax_compilation_cache_dir)


def jit(fn: Callable | None = None, *, out_structure: Callable[[], Any] | None = None, **kwargs) -> Callable:
    """`equinox.filter_jit` with the project's compiler options for the backend in use.

    Use as `jit(fn, **kw)` or as a decorator (`@jit` or `@jit(donate="all")`); `kw` goes to
    `equinox.filter_jit`. The options (`compiler_options()`) are decided at the first call, so
    wrapping a function at import starts no JAX backend. `out_structure`: a function returning
    any value with the pytree structure of `fn`'s output (no tracing needed); with it, calls
    inside `program_cache` run `fn`'s exported program (`kw` does not apply to that program).
    """
    if "compiler_options" in kwargs:
        raise TypeError("jit chooses compiler_options itself; use equinox.filter_jit directly")
    if fn is None:
        return functools.partial(jit, out_structure=out_structure, **kwargs)
    return _LazyJit(fn, kwargs, out_structure)


_PROGRAM_DIR: pathlib.Path | None = None


@functools.cache
def _source_digest() -> str:
    """SHA-256 of the package's Python sources (part of every exported program's key)."""
    digest = hashlib.sha256()
    for f in sorted(pathlib.Path(__file__).parent.rglob("*.py")):
        digest.update(f.read_bytes())
    return digest.hexdigest()


def program_cache_dir(compilation_cache: pathlib.Path | None) -> pathlib.Path | None:
    """Where the command line keeps traced programs: `programs/` in the compilation cache, or
    `None` when that is off or `JAXDEBLUR_PROGRAM_CACHE` is `off`."""
    if compilation_cache is None or os.environ.get(PROGRAM_CACHE_ENV, "").strip().lower() == "off":
        return None
    return compilation_cache / "programs"


@contextlib.contextmanager
def program_cache(path: str | os.PathLike | None):
    """Within the block, functions jitted with an `out_structure` run their `jax.export`ed
    programs, kept in `path` (created if missing; `None`: no change). Their results equal the
    direct calls' (the same program); a process that calls them again skips their tracing."""
    global _PROGRAM_DIR
    if path is None:
        yield None
        return
    previous, _PROGRAM_DIR = _PROGRAM_DIR, pathlib.Path(path)
    _PROGRAM_DIR.mkdir(parents=True, exist_ok=True)
    try:
        yield _PROGRAM_DIR
    finally:
        _PROGRAM_DIR = previous


def default_cache_dir() -> pathlib.Path:
    """`$XDG_CACHE_HOME/jaxdeblur/jax`, or `~/.cache/jaxdeblur/jax` without `XDG_CACHE_HOME`."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(base) / "jaxdeblur" / "jax"


def enable_compilation_cache(path: str | os.PathLike | None = None) -> pathlib.Path | None:
    """Turn on JAX's persistent compilation cache for this process, in `path`.

    Compiled XLA programs are written to the directory and read back by later processes with
    the same program, JAX version and device, which skips their compilation (the estimator's
    core takes 20 to 60 s to compile on a CPU). Every program JAX compiles from then on in this
    process is cached (JAX's settings are process-wide), whatever its compile time.

    Arguments:
        path: the cache directory (created if missing). `None` takes the environment variable
            `JAXDEBLUR_CACHE_DIR` when it is set (`off`, or empty, disables the cache: nothing
            is changed and `None` returned), else `default_cache_dir()`
            (`$XDG_CACHE_HOME/jaxdeblur/jax` or `~/.cache/jaxdeblur/jax`).

    Returns:
        The directory in use, or `None` when disabled. The command line calls this at start-up;
        from Python it is opt-in.
    """
    if path is None:
        env = os.environ.get(CACHE_ENV)
        if env is not None:
            if env.strip() == "" or env.strip().lower() == "off":
                return None
            path = env
        else:
            path = default_cache_dir()
    path = pathlib.Path(path).expanduser().resolve()
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    # Cache every program, however quick its compile or small its executable: ours are few,
    # and the many sub-second ones (FFT deconvolution, host-side steps) add up at start-up.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    # JAX decides once per process whether the cache is on (at its first compile): forget that
    # decision so a cache enabled after earlier compiles takes effect.
    from jax.experimental.compilation_cache import compilation_cache

    compilation_cache.reset_cache()
    return path
