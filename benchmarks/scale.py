"""`benchmarks/results/scale.md`: the scale figures gathered from the results files that hold them.

    python benchmarks/scale.py

Runs nothing: it reads `streaming.json`, `devices.json`, `cluster_quick.json` (or
`cluster.json` when present) and `sweep.json`, and writes every figure with the command and the
commit of the file it came from, so that scale.md quotes nothing its sources do not contain.
Rerun the four benchmarks first (`python scripts/reproduce.py --only streaming devices cluster
sweep scale`) to refresh the figures.
"""

import json
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _common  # noqa: E402

RESULTS = _common.RESULTS


def load(*names: str) -> tuple[str, dict] | tuple[None, None]:
    for name in names:
        path = RESULTS / name
        if path.exists():
            return name, json.loads(path.read_text())
    return None, None


def source(name: str, d: dict) -> str:
    rec = d.get("record") or {}
    meta = d.get("meta") or {}
    command = rec.get("command") or d.get("command") or meta.get("command") or "?"
    commit = rec.get("commit_short") or d.get("commit") or meta.get("commit") or "not recorded"
    load = (rec.get("machine") or d.get("machine") or {}).get("load_average")
    text = f"`{command}`, commit {commit}, `{name}`"
    if load:
        text += ", load average " + " / ".join(f"{v:.1f}" for v in load)
    elif "load_start" in json.dumps(d)[:100000] and d.get("runs"):
        text += ", load average " + ", ".join(f"{r['load_start']:.0f} to {r['load_end']:.0f}" for r in d["runs"])
    note = meta.get("note") or (d.get("machine") or {}).get("note")
    return text + (f"; {note}" if note else "")


def streaming(lines):
    name, d = load("streaming.json")
    if not d:
        return
    s = d["summary"]
    lines += [f"## Streaming: bounded memory ({source(name, d)})", "",
              f"{s['events']:,} events, {s['frames']} frames ({s['fps']:g} Hz, {1e3 * s['exposure_s']:g} ms "
              f"exposures), HDF5 recording of {s['file_mb']:.0f} MB:", "",
              "| | time | frames/s | peak resident memory |", "|---|---|---|---|",
              f"| `open_recording` + `iter_frames`, every frame | {s['stream_iter_s_median']:.2f} s (median) | "
              f"{s['stream_frames_per_s']:.0f} | +{s['stream_peak_rss_increase_mb']:.1f} MB |"]
    if "whole" in s:
        lines.append(f"| `read_recording`, the whole file (peer) | {s['whole']['seconds']:.1f} s | | "
                     f"+{s['whole']['peak_rss_increase_mb']:.0f} MB |")
    if "deblur" in s:
        db = s["deblur"]
        lines.append(f"| `deblur` on streamed frames (first {len(db['status'])}) | "
                     f"{db['steady_median_s']:.2f} s per frame steady, {db['first_s']:.1f} s first (compile) | "
                     f"{1 / db['steady_median_s']:.2f} | |")
    a = s.get("aedat4_traffic")
    if a:
        lines += ["", f"AEDAT4 ({a['file']}): the rolling buffer held at most {a['peak_buffered_events']:,} of "
                      f"{a['n_events']:,} events over {a['frames']} frames "
                      f"({100 * a['peak_buffered_events'] / a['n_events']:.1f} %)."]
    lines.append("")


def devices(lines):
    name, d = load("devices.json")
    if not d:
        return
    lines += [f"## Devices: frames sharded over forced host devices ({source(name, d)})", "",
              f"{d['frames']} simulated frames of {d['sensor'][0]}x{d['sensor'][1]}; frames/s, steady state:", "",
              "| devices | estimate_kernels, batched | per-frame loop | deconvolution |", "|---|---|---|---|"]
    for r in d["runs"]:
        loop = r.get("estimate_loop", {}).get("frames_per_s")
        dec = []
        for key, label in (("deconvolve_loop", "loop"), ("deconvolve_vmap", "vmap"), ("deconvolve_sharded", "sharded")):
            if key in r:
                dec.append(f"{label} {r[key]['frames_per_s']:.2f}")
        lines.append(f"| {r['devices']} | {r['estimate']['frames_per_s']:.2f} | "
                     f"{f'{loop:.2f}' if loop else ''} | {', '.join(dec)} |")
    lines += ["", f"Forced host devices share the machine's {d.get('cpu_count', '?')} cores.", ""]


def cluster(lines):
    name, d = load("cluster.json", "cluster_quick.json")
    if not d:
        return
    lines += [f"## Cluster: Dask workers ({source(name, d)})", "",
              f"{d['set']['frames']} frames ({d['set']['recordings']} recordings, {d['set']['deblurred_frames']} "
              "deblurred):", "", "| | frames/s, warm | cold, s |", "|---|---|---|",
              f"| serial, in-process | {d['serial']['frames_per_s_warm']:.2f} | {d['serial']['cold_s']:.0f} |"]
    for r in d["cluster"]:
        lines.append(f"| LocalCluster, {r['workers']} worker{'s' if r['workers'] > 1 else ''} | "
                     f"{r['frames_per_s_warm']:.2f} | {r['cold_s']:.0f} |")
    by = {r["workers"]: r["frames_per_s_warm"] for r in d["cluster"]}
    if 1 in by and 2 in by:
        lines.append(f"\n2 workers against 1: {by[2] / by[1]:.2f}x.")
    lines.append("")


def sweep(lines):
    name, d = load("sweep.json")
    if not d:
        return
    lines += [f"## Sweeps: each way of `estimate_sweep` against separate calls ({source(name, d)})", "",
              f"{d['scene']['image']}/{d['scene']['pattern']} {d['scene']['sensor_size'][0]}x"
              f"{d['scene']['sensor_size'][1]}, {d['scene']['events']:,} events.", "",
              "| grid | way | steady, s | compile, s | speed against separate calls | largest window difference, px |",
              "|---|---|---|---|---|---|"]
    for g in d["grids"]:
        grid = f"{' x '.join(g['names'])} ({g['points']} points)"
        for way, speed in g["speedup"].items():
            lines.append(f"| {grid} | {way} | {g['steady_s'][way]:.2f} | {g['compile_s'][way]:.1f} | {speed:.2f}x | "
                         f"{g['accuracy'][way]['max_px']:.3g} |")
        lines.append(f"| {grid} | separate calls | {g['steady_s']['separate']:.2f} | {g['compile_s']['single']:.1f} (one) "
                     "| 1x | |")
    lines.append("")


def main() -> None:
    rec = _common.record()
    lines = ["# Scale: streaming, devices, cluster, sweeps (generated from the results files)",
             "Every figure below is read from the results file named in its heading (command and commit "
             "there). Times from a loaded machine are inflated; ratios within one run are what they say.", ""]
    for part in (streaming, devices, cluster, sweep):
        part(lines)
    body = lines[:1] + [""] + _common.record_lines(rec) + [""] + lines[1:]
    (RESULTS / "scale.md").write_text("\n".join(body).rstrip() + "\n")
    print("wrote", RESULTS / "scale.md")


if __name__ == "__main__":
    main()
