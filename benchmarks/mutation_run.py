"""Deliberate mutations of the package: does the test suite notice?

Each mutation is applied to a temporary copy of the checkout's tracked files (the checkout itself
is never edited), then the test files that should catch it run against that copy
(`PYTHONPATH=<copy>`, no `-x`, so every failing test is listed). A mutation that no test fails
"survives": the tests would pass through that regression.

    python benchmarks/mutation_run.py [--only NAME ...] [--out benchmarks/results/mutation_run]

Writes `<out>.json` (one row per mutation: files run, failing tests, runtime, commit) and
`<out>.md`. A mutation whose text is not found in the copy is reported as such (the code moved:
update the mutation), never silently skipped.
"""

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from _common import commit, load_sentence, machine  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]

# (name, description, file, old text, new text, test files that should catch it)
MUTATIONS = [
    ("warp_sign", "`_contrast.warp`: `x + s u` for `x - s u` (events warped the wrong way)",
     "jaxdeblur/_contrast.py",
     "    return x - s * u[0], y - s * u[1]\n",
     "    return x + s * u[0], y + s * u[1]\n",
     ["tests/test_contrast.py", "tests/test_core_api.py"]),
    ("warp_sign_model", "`_motion.Translation.warp`: `+` for `-` (the motion model's warp)",
     "jaxdeblur/_motion.py",
     "        return x - s * params[0], y - s * params[1]\n",
     "        return x + s * params[0], y + s * params[1]\n",
     ["tests/test_contrast.py", "tests/test_core_api.py"]),
    ("no_midpoint_correction", "`_trajectory.point_velocities` returns its input unchanged",
     "jaxdeblur/_trajectory.py",
     "    v = xp.asarray(window_velocities)\n    n = v.shape[0]\n",
     "    v = xp.asarray(window_velocities)\n    return v\n    n = v.shape[0]\n",
     ["tests/test_trajectory.py", "tests/test_core_api.py"]),
    ("kernel_shift_1px", "`_kernel.rasterise_kernel`: the kernel rolled by one pixel along x",
     "jaxdeblur/_kernel.py",
     "    return (k / total).astype(np.float32)\n",
     "    return np.roll((k / total).astype(np.float32), 1, axis=1)\n",
     ["tests/test_trajectory.py", "tests/test_core_api.py"]),
    ("half_sharded_batch", "`_batch.solve_frames` on several devices: the second half of each batch "
     "gets the first half's windows (half the frames solved, their results returned twice)",
     "jaxdeblur/_batch.py",
     "    windows = place(windows, devs)\n",
     "    if len(devs) > 1:\n"
     "        half = windows.x.shape[0] // 2\n"
     "        windows = jax.tree.map(lambda a: np.concatenate([np.asarray(a)[:half]] * 2), windows)\n"
     "    windows = place(windows, devs)\n",
     ["tests/test_batch.py"]),
]


def copy_checkout(dest: pathlib.Path) -> None:
    """The tracked files of the checkout as they are in the working tree (uncommitted edits too)."""
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    subprocess.run(["tar", "--null", "-T", "-", "-cf", str(dest / "src.tar")], cwd=ROOT, input=files,
                   check=True)
    subprocess.run(["tar", "-xf", "src.tar"], cwd=dest, check=True)
    (dest / "src.tar").unlink()


def failing_tests(junit: pathlib.Path) -> tuple[list[str], int]:
    """`file::test` of every failed or errored test case, and the number of cases run."""
    if not junit.exists():
        return [], 0
    root = ET.parse(junit).getroot()
    out, n = [], 0
    for case in root.iter("testcase"):
        n += 1
        if case.find("failure") is not None or case.find("error") is not None:
            path = case.get("classname", "").replace(".", "/") + ".py"
            out.append(f"{path}::{case.get('name')}")
    return out, n


def run_mutation(name, desc, path, old, new, files, python: str) -> dict:
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=f"mut_{name}_") as tmp:
        copy = pathlib.Path(tmp)
        copy_checkout(copy)
        target = copy / path
        text = target.read_text()
        if text.count(old) != 1:
            return {"mutation": name, "description": desc, "file": path, "test_files": files,
                    "error": f"mutation text found {text.count(old)} times (expected once)"}
        target.write_text(text.replace(old, new))
        junit = copy / "junit.xml"
        env = dict(os.environ, PYTHONPATH=str(copy))
        proc = subprocess.run(["nice", "-n", "5", python, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                               f"--junitxml={junit}", *files], cwd=copy, env=env,
                              capture_output=True, text=True)
        failed, n = failing_tests(junit)
        tail = proc.stdout.strip().splitlines()[-1:] if proc.stdout.strip() else []
    return {"mutation": name, "description": desc, "file": path, "test_files": files,
            "tests_run": n, "failing_tests": failed, "caught": bool(failed), "pytest_rc": proc.returncode,
            "summary": tail[0] if tail else "", "runtime_s": round(time.perf_counter() - start, 1)}


def write_md(rows: list[dict], out: pathlib.Path, meta: dict) -> None:
    lines = ["# Mutation run", "",
             f"Commit `{meta['commit']}`. Each mutation applied to a copy of the checkout; the listed test "
             "files run against it (`benchmarks/mutation_run.py`). " + load_sentence(meta["machine"]), "",
             "| mutation | test files run | failing tests | caught | runtime s |",
             "|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['mutation']} | {', '.join(r['test_files'])} | {r['error']} | - | - |")
            continue
        failed = "<br>".join(f"`{f}`" for f in r["failing_tests"]) or "none (survives)"
        lines.append(f"| {r['mutation']}: {r['description']} | {', '.join(pathlib.Path(f).name for f in r['test_files'])} "
                     f"| {failed} | {'yes' if r['caught'] else 'NO'} | {r['runtime_s']:.0f} |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", help="mutation names to run (default all)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "mutation_run"))
    ap.add_argument("--python", default=sys.executable)
    args = ap.parse_args()
    out = pathlib.Path(args.out)
    previous = {}
    if out.with_suffix(".json").exists():  # --only updates those rows and keeps the others
        previous = {r["mutation"]: r for r in json.loads(out.with_suffix(".json").read_text())["rows"]}
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                           capture_output=True, text=True).stdout.strip()
    meta = {"commit": commit() + ("+uncommitted" if dirty else ""), "machine": machine()}
    rows = {m[0]: previous[m[0]] for m in MUTATIONS if m[0] in previous}
    for m in MUTATIONS:
        if args.only and m[0] not in args.only:
            continue
        r = run_mutation(*m, python=args.python) | {"commit": meta["commit"]}
        print(json.dumps(r), flush=True)
        rows[m[0]] = r
        ordered = [rows[n[0]] for n in MUTATIONS if n[0] in rows]
        out.with_suffix(".json").write_text(json.dumps({**meta, "rows": ordered}, indent=1) + "\n")
        write_md(ordered, out, meta)  # after every mutation: a partial run keeps what it found


if __name__ == "__main__":
    main()
