"""Fuzzed readers: at least N mutated files, each read in a worker process.

    nice -n 10 python benchmarks/fuzz_readers.py [--cases 14000] [--seed 0] [--timeout 10]

Seeds: a small valid file of every format `tests/helpers/fuzz.py` writes (text, csv, npz,
compressed npz, DSEC and flat HDF5, HDF5 recording, PNG, npy, Prophesee RAW in EVT 2.0, 2.1 and
3.0 with trigger edges, Prophesee DAT) and, where a `shared/data` folder beside the checkout has
them, the real AEDAT4 recordings of at most 2 MB: 14 seeds, so the default 14,000 cases give each
1000. The cases cycle through the seeds. Each case copies a seed, applies 1-3
mutations drawn from a seeded RNG (byte flips, truncation, 0x00/0xFF runs, insertions, and the
format's structural ones) and reads it with the public reader in a worker whose address space
is capped (`RLIMIT_AS`), with a per-case deadline: a hang kills and restarts the worker.
Outcomes: read (valid result), InputError (one line), other (anything else: an exception, an
invalid result, memory over the bound, a hang or a crash). Writes
benchmarks/results/fuzz_readers.{json,md}.
"""

import argparse
import collections
import json
import multiprocessing as mp
import pathlib
import shutil
import struct
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import numpy as np  # noqa: E402

from _common import commit  # noqa: E402

AEDAT_SEED_MAX = 2_000_000  # bytes: the smaller real recording (1.2 MB) is a seed, the 6 MB one is not


def aedat_seed(src: pathlib.Path, dst: pathlib.Path) -> pathlib.Path | None:
    """A copy of `src` when it is small enough to decode thousands of times, else None. (The
    aedat decoder needs the file's trailing data table, so a file cut short is not a seed.)"""
    if src.stat().st_size > AEDAT_SEED_MAX:
        return None
    shutil.copy(src, dst)
    return dst


def _worker(conn, limit):
    import resource
    import warnings

    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    warnings.simplefilter("ignore")
    from tests.helpers import fuzz

    conn.send("ready")
    while True:
        job = conn.recv()
        if job is None:
            return
        kind, seed, case, ops = job
        shutil.copy(seed, case)
        fuzz.mutate(pathlib.Path(case), ops)
        conn.send(fuzz.run_case(kind, pathlib.Path(case)))


class Worker:
    def __init__(self, limit):
        self.limit = limit
        self.start()

    def start(self):
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker, args=(child, self.limit), daemon=True)
        self.proc.start()
        assert self.conn.recv() == "ready"

    def run(self, job, timeout):
        self.conn.send(job)
        if self.conn.poll(timeout):
            try:
                return self.conn.recv()
            except EOFError:
                pass
            self.proc.join()
            code = self.proc.exitcode
            self.start()
            return ("other", f"worker crashed (exit {code})", float("nan"), 0)
        self.proc.kill()
        self.proc.join()
        self.start()
        return ("other", f"hang: no answer in {timeout} s", timeout, 0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=14_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=10.0, help="per-case deadline, s")
    ap.add_argument("--memory-gib", type=float, default=6.0, help="worker address-space cap, GiB")
    args = ap.parse_args()
    from tests.helpers import fuzz

    d = pathlib.Path(tempfile.mkdtemp(prefix="fuzz_readers_"))
    seeds = {}
    for fmt in fuzz.FORMATS:
        (d / fmt).mkdir()
        seeds[fmt] = fuzz.seed_file(fmt, d / fmt)
    shared = ROOT.parent / "shared" / "data"
    for src in sorted(shared.glob("*.aedat4")):
        (d / f"aedat4_{src.stem}").mkdir()
        if (seed := aedat_seed(src, d / f"aedat4_{src.stem}" / "seed.aedat4")) is not None:
            seeds[f"aedat4_{src.stem}"] = seed
    worker = Worker(int(args.memory_gib * (1 << 30)))
    rng = np.random.default_rng(args.seed)
    per = collections.defaultdict(collections.Counter)
    others, slowest = [], None
    names = sorted(seeds)
    seed_ok = {n: worker.run((n.split("_")[0] if n.startswith("aedat4") else n, str(seeds[n]),
                              str(d / n / f"check{seeds[n].suffix}"), []), args.timeout)[:2] for n in names}
    start = time.perf_counter()
    for i in range(args.cases):
        name = names[i % len(names)]
        kind = "aedat4" if name.startswith("aedat4") else name
        ops = []
        for _ in range(int(rng.integers(1, 4))):
            choices = fuzz.BYTE_OPS + fuzz.STRUCT_OPS[kind] * 2
            ops.append((choices[int(rng.integers(len(choices)))], float(rng.random()), float(rng.random()),
                        int(rng.integers(0, 1000))))
        outcome, detail, seconds, peak = worker.run(
            (kind, str(seeds[name]), str(d / name / f"case{seeds[name].suffix}"), ops), args.timeout)
        per[name][outcome] += 1
        if outcome == "other":
            others.append({"format": name, "ops": ops, "detail": detail})
        if slowest is None or seconds > slowest["seconds"]:
            slowest = {"format": name, "ops": ops, "seconds": seconds, "outcome": outcome, "detail": detail[:200]}
    total_s = time.perf_counter() - start
    worker.conn.send(None)
    shutil.rmtree(d, ignore_errors=True)
    out = ROOT / "benchmarks" / "results"
    result = {
        "command": "nice -n 10 python benchmarks/fuzz_readers.py " + " ".join(sys.argv[1:]),
        "commit": commit(), "cases": args.cases, "seconds": total_s, "timeout_s": args.timeout,
        "memory_cap_gib": args.memory_gib,
        "seeds_read": {n: v[0] for n, v in seed_ok.items()},
        "per_format": {n: dict(c) for n, c in sorted(per.items())},
        "totals": dict(sum(per.values(), collections.Counter())), "slowest": slowest, "other": others[:50],
    }
    (out / "fuzz_readers.json").write_text(json.dumps(result, indent=1) + "\n")
    lines = [f"# Fuzzed readers: {args.cases} cases", "", f"`{result['command']}` at {result['commit']}, "
             f"{total_s:.0f} s, per-case deadline {args.timeout:g} s, worker address space capped at "
             f"{args.memory_gib:g} GiB.", "", "| seed | seed reads | cases | read | InputError | other |",
             "|---|---|---|---|---|---|"]
    for n, c in sorted(per.items()):
        lines.append(f"| {n} | {seed_ok[n][0]} | {sum(c.values())} | {c['read']} | {c['InputError']} | {c['other']} |")
    t = result["totals"]
    lines += [f"| **all** | | {args.cases} | {t.get('read', 0)} | {t.get('InputError', 0)} | {t.get('other', 0)} |", "",
              f"Slowest case: {slowest['format']} {slowest['ops']} {slowest['seconds']:.3f} s ({slowest['outcome']})."]
    if others:
        lines += ["", "Other outcomes (first 20):", ""] + [f"- {o['format']} {o['ops']}: {o['detail']}" for o in others[:20]]
    (out / "fuzz_readers.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
