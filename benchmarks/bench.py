"""`jaxdeblur bench` with its results recorded: benchmarks/results/bench.{json,md}.

    python benchmarks/bench.py                 # the command's defaults (100 k and 250 k events)
    python benchmarks/bench.py --quick         # 100 k events, 2 repeats: bench_quick.*
    python benchmarks/bench.py --report-only   # bench.md again from bench.json

The measurement is `jaxdeblur bench`'s own (the same scene, counts and timing; eventcv on the
same events and windows, warmed up and timed the same way, both accuracies side by side); this
script adds the record every results file carries and writes the Markdown. Like the command,
it runs with the persistent compilation cache and the traced-program cache on, in a fresh
temporary folder: the first calls compile, and the warm-cache starts read what they wrote.
"""

import argparse
import json
import pathlib
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402

from jaxdeblur import enable_compilation_cache  # noqa: E402
from jaxdeblur._bench import run_bench  # noqa: E402  (documented internal: the command's body)
from jaxdeblur._compile import program_cache, program_cache_dir  # noqa: E402


def markdown(d: dict) -> list[str]:
    s = d["scene"]
    lines = [
        "# `jaxdeblur bench` on this machine",
        f"Scene: scikit-image {s['image']}, {s['pattern']} path, {s['sensor_size'][0]}x{s['sensor_size'][1]}, "
        f"{s['blur_length_px']:g} px blur, events thinned (seeded) to each count; N = {d['n_windows']} windows, "
        f"{d['deconv']} deconvolution; steady state = median of {d['repeats']} after a warm-up. "
        + ("eventcv: its translation model on the same events and windows, timed the same way; slicing and "
           "conversion inside both timers (ours also fits the trajectory and makes the kernel)."
           if any("eventcv" in r for r in d["rows"]) else
           "eventcv (this file predates the fair timing): one pass without a warm-up over the same "
           "windows, slicing and conversion inside its timer only; its accuracy was not recorded."),
        "",
        "| events | velocity error (per-window) | PSNR in / out dB | kernel ms | compile s | warm start s | "
        "deconv ms | compile s | warm start s | frames/s | eventcv ms | eventcv velocity error | eventcv / ours |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def warm(t):
        return f"{t['warm_start_s']:.2f}" if t.get("warm_start_s") is not None else "n/a"

    for r in d["rows"]:
        ke, dc, peer = r["kernel_estimation"], r["deconvolution"], r.get("eventcv")
        per_window = r.get("velocity_error_windows_median")
        lines.append(
            f"| {r['events']:,} | {100 * r['velocity_error_median']:.2f} %"
            + (f" ({100 * per_window:.2f} %)" if per_window is not None else "")
            + f" | {r['psnr_input_db']:.2f} / {r['psnr_output_db']:.2f} | {1e3 * ke['steady_s']:.0f} | "
            f"{ke['compile_s']:.1f} | {warm(ke)} | {1e3 * dc['steady_s']:.0f} | {dc['compile_s']:.1f} | {warm(dc)} | "
            f"{r['frames_per_s']:.2f} | "
            + (f"{1e3 * peer['steady_s']:.0f} | {100 * peer['velocity_error_median']:.2f} %"
               + (f" (no motion found in {peer['windows_without_motion']} of {peer['windows']} windows)"
                  if peer.get("windows_without_motion") else "") + " | "
               f"{r['eventcv_over_ours']:.1f}x |" if peer else
               (f"n/a | not recorded | {r['eventcv_over_ours']:.1f}x (not warmed up) |"
                if "eventcv_over_ours" in r else "n/a | n/a | n/a |")))
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    stem = "bench_quick" if args.quick else "bench"
    if args.report_only:
        d = json.loads((_common.RESULTS / f"{stem}.json").read_text())
        rec = d.get("record")
        lines = markdown(d)
        head = (_common.record_lines(rec, d.get("wall_s")) if rec else
                [f"Command: `jaxdeblur bench --json benchmarks/results/{stem}.json` (commit not recorded in "
                 "the JSON; its machine load not recorded)."])
        (_common.RESULTS / f"{stem}.md").write_text("\n".join(lines[:1] + [""] + head + [""] + lines[1:]) + "\n")
        return
    rec = _common.record()
    start = time.perf_counter()
    kw = dict(event_counts=(100_000,), repeats=2) if args.quick else {}
    with tempfile.TemporaryDirectory() as folder:
        with program_cache(program_cache_dir(enable_compilation_cache(folder))):
            d = run_bench(**kw)
    paths = _common.write_results(stem, d, markdown(d), rec, time.perf_counter() - start)
    print((_common.RESULTS / f"{stem}.md").read_text())
    print("wrote", *paths)


if __name__ == "__main__":
    main()
