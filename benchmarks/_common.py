"""Helpers the benchmark scripts share: the commit, the machine, and process memory."""

import os
import pathlib
import platform
import subprocess
import time

import numpy as np


def commit() -> str:
    """Short hash of the checkout the benchmark runs from ("" outside git)."""
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=pathlib.Path(__file__).parent).stdout.strip()
    except OSError:
        return ""


def machine() -> dict:
    """Cores, platform and load average; `busy` when other work held more than half the cores
    (then timings are noisy and inflated)."""
    load = list(os.getloadavg())
    cores = os.cpu_count() or 1
    return {"cpu_count": cores, "platform": platform.platform(), "load_average": load,
            "busy": load[0] > 0.5 * cores}


def load_sentence(m: dict) -> str:
    """How loaded the machine was, for a results file."""
    text = "Load average " + ", ".join(f"{v:.1f}" for v in m["load_average"]) + f" on {m['cpu_count']} cores"
    return text + (" (shared with other jobs: timings are noisy)." if m["busy"] else " (a quiet machine).")


def status_bytes(field: str) -> int:
    """A `/proc/self/status` memory field (`VmRSS`, `VmHWM`, ...) in bytes."""
    with open("/proc/self/status") as f:
        line = next(line for line in f if line.startswith(field + ":"))
    return int(line.split()[1]) * 1024  # kB


def reset_peak() -> bool:
    """Reset the process's peak RSS (VmHWM) to its current RSS (Linux >= 4.0)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


# --- honest records: what every results file states about how it was made ---

PACKAGES = ("jaxdeblur", "jax", "jaxlib", "equinox", "optimistix", "numpy", "scipy",
            "scikit-image", "opencv-python-headless", "h5py", "eventcv", "dask", "distributed")
REPO = pathlib.Path(__file__).resolve().parent.parent
RESULTS = REPO / "benchmarks" / "results"


def _git(*args: str, strip: bool = True) -> str:
    try:
        out = subprocess.run(["git", *args], capture_output=True, text=True, cwd=REPO).stdout
    except OSError:
        return ""
    return out.strip() if strip else out


def versions() -> dict:
    """Installed versions of Python and the packages a benchmark's figures depend on."""
    from importlib import metadata

    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def record(argv: list[str] | None = None) -> dict:
    """How a results file was made: the command (as typed, from the repository root), the commit
    (full and short), whether the tree was clean (`git status --porcelain` empty; the changed
    paths otherwise), the commit that last changed `jaxdeblur/`, package versions, the machine
    and its load, and the UTC time. Call it before the run (the load then is the one that
    matters) and pass it to `write_results`."""
    import datetime
    import sys

    argv = sys.argv if argv is None else argv
    script = pathlib.Path(argv[0])
    try:
        script = script.resolve().relative_to(REPO)
    except ValueError:
        pass
    dirty = [line for line in _git("status", "--porcelain", strip=False).splitlines() if line.strip()]
    return {
        "command": " ".join(["python", str(script), *argv[1:]]),
        "commit": _git("rev-parse", "HEAD"),
        "commit_short": _git("rev-parse", "--short", "HEAD"),
        "clean": not dirty,
        "changed_paths": [line[3:] for line in dirty][:50],
        "package_commit": _git("log", "-1", "--format=%h", "--", "jaxdeblur"),
        "versions": versions(),
        "machine": machine(),
        "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def record_lines(rec: dict, wall_s: float | None = None) -> list[str]:
    """The Markdown header lines that state a record (command, commit, clean, versions, load)."""
    tree = "clean tree" if rec["clean"] else (
        "uncommitted changes in " + ", ".join(rec["changed_paths"][:8])
        + (" ..." if len(rec["changed_paths"]) > 8 else ""))
    took = f"; {wall_s / 60:.1f} min" if wall_s is not None else ""
    v = rec["versions"]
    return [
        f"Command: `{rec['command']}` (commit {rec['commit_short']}, {tree}{took}; "
        f"{rec['date_utc']}).",
        "Versions: " + ", ".join(f"{k} {val}" for k, val in v.items()) + ".",
        load_sentence(rec["machine"]),
    ]


def write_results(stem: str, data: dict, markdown: list[str], rec: dict,
                  wall_s: float | None = None) -> tuple[pathlib.Path, pathlib.Path]:
    """Write `benchmarks/results/<stem>.json` (`data` with `record` and `wall_s` added) and
    `<stem>.md` (`markdown`: its first line the title, the record's lines inserted after it).
    The one writer of results files, so that none lacks its record."""
    import json

    RESULTS.mkdir(parents=True, exist_ok=True)
    data = {"record": rec, "wall_s": wall_s, **data}
    js = RESULTS / f"{stem}.json"
    js.write_text(json.dumps(data, indent=1, default=float) + "\n")
    md = RESULTS / f"{stem}.md"
    body = markdown[:1] + [""] + record_lines(rec, wall_s) + [""] + markdown[1:]
    md.write_text("\n".join(body).rstrip() + "\n")
    return js, md


def stamp(paths, rec: dict) -> None:
    """Add `rec` to results files a script has just written: as `record` in each JSON, as the
    record's lines after the title of each Markdown file. For scripts that write their own
    files; new scripts call `write_results` instead."""
    import json

    for path in map(pathlib.Path, paths):
        if not path.exists():
            continue
        if path.suffix == ".json":
            data = json.loads(path.read_text())
            data.pop("record", None)
            path.write_text(json.dumps({"record": rec, **data}, indent=1, default=float) + "\n")
        elif path.suffix == ".md":
            lines = path.read_text().splitlines()
            path.write_text("\n".join(lines[:1] + [""] + record_lines(rec) + lines[1:]) + "\n")


def record_on_exit() -> dict:
    """`record()` now, and at exit `stamp` every file in benchmarks/results/ that this process
    wrote (modified since this call). One call at the top of a script's `main` gives every
    results file it writes its record."""
    import atexit
    import time

    rec, start = record(), time.time()

    def _stamp():
        RESULTS.mkdir(parents=True, exist_ok=True)
        stamp([p for p in RESULTS.iterdir() if p.suffix in (".json", ".md") and p.stat().st_mtime >= start], rec)

    atexit.register(_stamp)
    return rec



def fastest(f, repeats: int) -> tuple[np.ndarray, float]:
    """`(result, s)`: `f()`'s array result (blocked on) and the fastest of `repeats` calls' wall
    time. Warm up (compile) before calling it."""
    best, out = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        out = np.asarray(f())
        best = min(best, time.perf_counter() - start)
    return out, best


def run_suite_benchmark(name: str, doc: str, quick: dict, run_scene, summary, markdown, progress) -> dict:
    """The command line of a benchmark over a scene suite (`benchmarks/suites.py`): `--suite`
    (tuning or held_out) and `--quick` (only the scenes named in `quick[suite]`). Runs
    `run_scene(scene) -> rows` on each scene (printing the scene name and `progress(rows)`), then writes
    `benchmarks/results/<name>_<suite>[_quick].json` (`suite`, `summary(rows)`, `rows`) and
    `.md` (`markdown(suite, rows, summary)`); returns the summary."""
    import argparse

    import suites

    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--suite", choices=sorted(suites.SUITES), default="tuning")
    ap.add_argument("--quick", action="store_true", help="three scenes of the suite")
    args = ap.parse_args()
    rec = record()
    chosen = [s for s in suites.SUITES[args.suite] if not args.quick or s.name in quick[args.suite]]
    start = time.perf_counter()
    rows = []
    for scene in chosen:
        part = run_scene(scene)
        rows += part
        print(scene.name, progress(part), flush=True)
    summ = summary(rows)
    stem = f"{name}_{args.suite}" + ("_quick" if args.quick else "")
    paths = write_results(stem, {"suite": args.suite, "summary": summ, "rows": rows},
                          markdown(args.suite, rows, summ), rec, time.perf_counter() - start)
    print("wrote", *paths)
    return summ
