"""Rerun the benchmarks the README quotes and regenerate its "How well it works" table.

    python scripts/reproduce.py                    # every benchmark, full runs (hours), then the table
    python scripts/reproduce.py --quick            # every benchmark's quick mode; table to
                                                   #   benchmarks/results/readme_table_quick.md
    python scripts/reproduce.py --only table1 heldout   # some benchmarks, then the table
    python scripts/reproduce.py --table-only       # the table from the results files as they are
    python scripts/reproduce.py --list             # the benchmarks and their commands

Each benchmark writes its own results (JSON and Markdown) to `benchmarks/results/`; the README
table is then written between `<!-- results:begin -->` and `<!-- results:end -->` from those
files only, so no figure in it is typed by hand. Every row names the command and the commit its
figures came from, and says "package changed since: <files>" when `jaxdeblur/` differs between
that commit and HEAD, naming the files (the figure is then due for a rerun). A quick run never touches the README: its
figures are smaller runs than the ones the README quotes.

Run from the repository root, with the package importable (`pip install -e .` or
`PYTHONPATH=.`); the benchmarks run one after another in child processes of this Python.
"""

import argparse
import ast
import json
import pathlib
import statistics
import subprocess
import sys
import time

REPO = pathlib.Path(__file__).resolve().parent.parent
RESULTS = REPO / "benchmarks" / "results"
README = REPO / "README.md"
BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"

# name -> (full command, quick command, results files read by the table). Commands are argv
# after the Python interpreter (benchmarks/bench.py is `jaxdeblur bench` with its record).
BENCHMARKS = {
    "table1": (["benchmarks/table1.py"], ["benchmarks/table1.py", "--quick"], ["table1.json"]),
    "heldout": (["benchmarks/heldout.py", "--suite", "held_out"],
                ["benchmarks/heldout.py", "--suite", "held_out", "--quick"], ["heldout_held_out.json"]),
    "heldout_joint": (["benchmarks/heldout.py", "--suite", "held_out", "--trajectory", "joint"],
                      ["benchmarks/heldout.py", "--suite", "held_out", "--trajectory", "joint", "--quick"],
                      ["heldout_held_out_joint.json"]),
    "tuning": (["benchmarks/heldout.py", "--suite", "tuning"],
               ["benchmarks/heldout.py", "--suite", "tuning", "--quick"], ["heldout_tuning.json"]),
    "tuning_joint": (["benchmarks/heldout.py", "--suite", "tuning", "--trajectory", "joint"],
                     ["benchmarks/heldout.py", "--suite", "tuning", "--trajectory", "joint", "--quick"],
                     ["heldout_tuning_joint.json"]),
    "bandwidth": (["benchmarks/bandwidth.py"], ["benchmarks/bandwidth.py", "--quick"], ["bandwidth.json"]),
    "pixel_lag": (["benchmarks/pixel_lag.py"], ["benchmarks/pixel_lag.py", "--quick"], ["pixel_lag.json"]),
    "joint_bias": (["benchmarks/joint_bias.py"], ["benchmarks/joint_bias.py", "--quick"], ["joint_bias.json"]),
    "joint_speed": (["benchmarks/joint_speed.py"], ["benchmarks/joint_speed.py", "--quick"], ["joint_speed.json"]),
    "edge_agreement": (["benchmarks/edge_agreement.py"], ["benchmarks/edge_agreement.py", "--quick"],
                       ["edge_agreement.json"]),
    "rotation": (["benchmarks/rotation.py", "--suite", "held_out"],
                 ["benchmarks/rotation.py", "--suite", "held_out", "--scene", "rocket/shake",
                  "--scene", "coins/linear", "--scene", "rocket/line"], ["rotation_held_out.json"]),
    "rotation_joint": (["benchmarks/rotation.py", "--suite", "held_out", "--trajectory", "joint"],
                       ["benchmarks/rotation.py", "--suite", "held_out", "--trajectory", "joint", "--scene",
                        "rocket/shake"], ["rotation_held_out_joint.json"]),
    "rotation_tuning_joint": (["benchmarks/rotation.py", "--suite", "tuning", "--trajectory", "joint"],
                              ["benchmarks/rotation.py", "--suite", "tuning", "--trajectory", "joint", "--scene",
                               "brick/shake"], ["rotation_tuning_joint.json"]),
    "heldout_auto": (["benchmarks/heldout.py", "--suite", "held_out", "--motion", "auto"],
                     ["benchmarks/heldout.py", "--suite", "held_out", "--motion", "auto", "--quick"],
                     ["heldout_held_out_auto.json"]),
    "rotation_tuning": (["benchmarks/rotation.py", "--suite", "tuning", "--figure", "docs/rotation_field.png"],
                        ["benchmarks/rotation.py", "--suite", "tuning", "--scene", "astronaut/linear"],
                        ["rotation_tuning.json"]),
    "edge_prior_tuning": (["benchmarks/edge_prior.py", "--suite", "tuning"],
                          ["benchmarks/edge_prior.py", "--suite", "tuning", "--quick"], ["edge_prior_tuning.json"]),
    "edge_prior": (["benchmarks/edge_prior.py", "--suite", "held_out"],
                   ["benchmarks/edge_prior.py", "--suite", "held_out", "--quick"], ["edge_prior_held_out.json"]),
    "flat_prior_tuning": (["benchmarks/flat_prior.py", "--suite", "tuning"],
                          ["benchmarks/flat_prior.py", "--suite", "tuning", "--quick"], ["flat_prior_tuning.json"]),
    "flat_prior": (["benchmarks/flat_prior.py", "--suite", "held_out"],
                   ["benchmarks/flat_prior.py", "--suite", "held_out", "--quick"], ["flat_prior_held_out.json"]),
    "recording": (["benchmarks/recording.py"], ["benchmarks/recording.py", "--quick"], ["recording.json"]),
    "aps_noise_tuning": (["benchmarks/aps_noise.py", "--suite", "tuning"],
                         ["benchmarks/aps_noise.py", "--suite", "tuning", "--quick"], ["aps_noise_tuning.json"]),
    "aps_noise": (["benchmarks/aps_noise.py", "--suite", "held_out"],
                  ["benchmarks/aps_noise.py", "--suite", "held_out", "--quick"], ["aps_noise_held_out.json"]),
    "do_no_harm_tuning": (["benchmarks/do_no_harm.py", "--suite", "tuning"],
                          ["benchmarks/do_no_harm.py", "--suite", "tuning", "--quick"], ["do_no_harm_tuning.json"]),
    "do_no_harm": (["benchmarks/do_no_harm.py", "--suite", "held_out"],
                   ["benchmarks/do_no_harm.py", "--suite", "held_out", "--quick"], ["do_no_harm_held_out.json"]),
    "field_deconv_tuning": (["benchmarks/field_deconv.py", "--suite", "tuning"],
                            ["benchmarks/field_deconv.py", "--suite", "tuning", "--scene", "camera/shake"],
                            ["field_deconv_tuning.json"]),
    "field_deconv": (["benchmarks/field_deconv.py", "--suite", "held_out"],
                     ["benchmarks/field_deconv.py", "--suite", "held_out", "--scene", "rocket/shake"],
                     ["field_deconv_held_out.json"]),
    "deconvolution": (["benchmarks/deconvolution.py"], ["benchmarks/deconvolution.py", "--quick"],
                      ["deconvolution.json"]),
    "bench": (["benchmarks/bench.py"], ["benchmarks/bench.py", "--quick"], ["bench.json"]),
    "kernel_estimation": (["benchmarks/kernel_estimation.py"], ["benchmarks/kernel_estimation.py", "--quick"],
                          ["kernel_estimation.json"]),
    "streaming": (["benchmarks/streaming.py"],
                  ["benchmarks/streaming.py", "--quick"], ["streaming.json"]),
    "devices": (["benchmarks/devices.py"], ["benchmarks/devices.py", "--quick"], ["devices.json"]),
    "cluster": (["benchmarks/cluster.py", "--quick"], ["benchmarks/cluster.py", "--quick"], ["cluster_quick.json"]),
    "sweep": (["benchmarks/sweep.py"], ["benchmarks/sweep.py", "--quick"], ["sweep.json"]),
    "scale": (["benchmarks/scale.py"], ["benchmarks/scale.py"], []),  # scale.md from the four above
    "sensitivity": (["benchmarks/sensitivity.py"], ["benchmarks/sensitivity.py", "--quick"], ["sensitivity.json"]),
    "fusion": (["benchmarks/fusion.py", "--gate"], ["benchmarks/fusion.py", "--quick"], ["fusion_gate.json"]),
}


def git(*args: str) -> str:
    return subprocess.run(["git", *args], capture_output=True, text=True, cwd=REPO).stdout.strip()


def load(name: str, quick: bool = False) -> dict | None:
    """A results JSON (its `_quick` twin when `quick` and one exists), or None when absent."""
    path = RESULTS / name
    if quick:
        twin = path.with_name(path.stem + "_quick.json")
        path = twin if twin.exists() else path
    return json.loads(path.read_text()) if path.exists() else None


def provenance(data: dict) -> tuple[str, str]:
    """`(command, commit)` a results file states (its `record` when it has one)."""
    rec = data.get("record") or {}
    meta = data.get("meta") or data.get("metadata") or {}
    command = rec.get("command") or data.get("command") or meta.get("command") or ""
    commit = rec.get("commit_short") or data.get("commit") or meta.get("commit") or ""
    if rec and not rec.get("clean", True):
        commit += " (uncommitted changes)"
    return command, commit[:7] + commit[40:] if len(commit) >= 40 else commit


def staleness(commit: str) -> str:
    """"package changed since: <files>" when `jaxdeblur/` differs between `commit` and HEAD (the
    files named, so a reader can judge whether the figure depends on them); "" otherwise."""
    sha = commit.split()[0] if commit else ""
    if not sha:
        return "commit not recorded"
    if subprocess.run(["git", "cat-file", "-e", sha + "^{commit}"], cwd=REPO, capture_output=True).returncode:
        return f"commit {sha} not in this history"
    changed = git("diff", "--name-only", sha, "HEAD", "--", "jaxdeblur").split()
    if not changed:
        return ""
    names = ", ".join(pathlib.PurePath(f).relative_to("jaxdeblur").as_posix() for f in changed[:4])
    return f"package changed since: {names}" + (f" and {len(changed) - 4} more" if len(changed) > 4 else "")


def source_cell(parts: list[tuple[str, str]]) -> str:
    """The command-and-commit cell of a row, from `(command, commit)` pairs."""
    cells = []
    for command, commit in parts:
        stale = staleness(commit)
        note = f"commit {commit.split()[0]}" if commit else "commit not recorded"
        if commit and " " in commit:
            note += ", uncommitted changes"
        if stale and stale != "commit not recorded":
            note += f"; {stale}"
        cells.append(f"`{command}` ({note})" if command else f"({note})")
    return "<br>".join(cells)


def paper_table1() -> dict:
    """The paper's Table 1, the literal constant `PAPER` of benchmarks/table1.py."""
    tree = ast.parse((REPO / "benchmarks" / "table1.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "PAPER" for t in node.targets):
            return ast.literal_eval(node.value)
    return {}


# --- one function per README row: (benchmark, result text, [(command, commit)]) or None ---


def row_table1(quick):
    d = load("table1.json", quick)
    if not d:
        return None
    s, pats = d["summary"], ("circle", "wave", "spiral")
    ours = ", ".join(f"{s[p]['ours_cho'][0]:.2f} / {s[p]['ours_cho'][1]:.3f}" for p in pats)
    gain = " / ".join(f"{s[p]['ours_cho'][0] - s[p]['input'][0]:+.1f}" for p in pats)
    gap = " / ".join(f"{s[p]['oracle_cho'][0] - s[p]['ours_cho'][0]:.1f}" for p in pats)
    paper = paper_table1()
    paper_gain = " / ".join(f"{paper[p][2][0] - paper[p][0][0]:+.1f}" for p in pats) if paper else ""
    worst = min(d["cases"], key=lambda c: c["scores"]["ours_cho"][0] - c["scores"]["oracle_cho"][0])
    text = (f"ours (Cho) {ours} (PSNR dB / SSIM on circle / wave / spiral, mean of "
            f"{len(d['cases']) // 3} images): {gain} dB over the input"
            + (f" (paper: {paper_gain})" if paper_gain else "")
            + f"; true-kernel Cho is {gap} dB higher (largest gap {worst['pattern']}/{worst['image']}, "
            f"{worst['scores']['ours_cho'][0]:.1f} against {worst['scores']['oracle_cho'][0]:.1f} dB)")
    if d.get("fusion_cases") and "sequence_fused" in s[pats[0]]:
        fg = [s[p]["sequence_fused"][0] - s[p]["sequence_unfused"][0] for p in pats]
        worst_f = min(c["fused"][0] - c["unfused"][0] for c in d["fusion_cases"])
        text += (f"; fusing K = 2 neighbours adds {' / '.join(f'{g:+.1f}' for g in fg)} dB, worst "
                 f"sequence {worst_f:+.2f} dB")
    text += ". In-sample: these scenes were used to tune the estimator (see the held-out row)"
    return "Table 1, simulated 320x240, 40 px blur (`table1.md`)", text, [provenance(d)]


def suite_text(d) -> str:
    s = d["summary"]
    return (f"{s['scenes']} scenes: ours minus the true kernel (same Cho) median {s['median_gap_db']:+.2f} dB, "
            f"within 1 dB on {s['within_1db_count']} of {s['scenes']}, worst {s['worst_gap_db']:+.1f} dB "
            f"({s['worst_scene']}), median kernel NCC {s['median_ncc']:.3f}, median velocity error "
            f"{100 * s['median_velocity_error']:.1f} %")


def row_heldout(quick):
    held, tuning = load("heldout_held_out.json", quick), load("heldout_tuning.json", quick)
    joint = load("heldout_held_out_joint.json", quick)
    tuning_joint = load("heldout_tuning_joint.json", quick)
    if not held and not tuning:
        return ("held-out suite (`benchmarks/suites.py`)",
                "not run yet: `python benchmarks/heldout.py` (held out) and "
                "`python benchmarks/heldout.py --suite tuning`", [])
    parts, prov = [], []
    for label, d in (("held out (never tuned on)", held), ("tuning set (Table 1's 9 + the refit's 18)", tuning)):
        if d:
            parts.append(f"{label}: {suite_text(d)}")
            prov.append(provenance(d))
        else:
            parts.append(f"{label}: not run yet")
    for label, d in (("held out, opt-in joint trajectory (`--trajectory joint`)", joint),
                     ("tuning set, joint trajectory", tuning_joint)):
        if d:
            parts.append(f"{label}: {suite_text(d)}")
            prov.append(provenance(d))
    return ("kernel estimation against the true kernel, held-out and tuning suites (`heldout_*.md`)",
            "; ".join(parts), prov)


def row_pixel_lag(quick):
    tuning, held = load("bandwidth.json", quick), load("heldout_held_out_lag_auto.json", quick)
    if not tuning or "pixel_lag" not in tuning:
        return None
    parts = []
    for label, group in (("band-limited (eventcv, 30 to 200 Hz)", [r for r in tuning["pixel_lag"] if r["cutoff_hz"] < 1e3]),
                         ("fast pixels (1e5 Hz)", [r for r in tuning["pixel_lag"] if r["cutoff_hz"] >= 1e3])):
        gain = [r["gap_correct_db"] - r["gap_off_db"] for r in group]
        parts.append(f"{label}, {len(group)} scenes: Cho's PSNR {statistics.mean(gain):+.2f} dB on average "
                     f"(worst {min(gain):+.2f}, best {max(gain):+.2f})")
    prov = [provenance(tuning)]
    grid = load("pixel_lag.json", quick)
    if grid:
        lagging = [r for r in grid["rows"] if r["cutoff_hz"] is not None]
        w = grid["within_1pct"]
        parts.append(f"speed ratio within 1 % of 1 on {w['off']} of {len(lagging)} band-limited scenes as recorded, "
                     f"{w['correct']} corrected (`pixel_lag.md`: 30 to 1000 Hz, 100 to 3000 px/s, two pixel models)")
        prov.append(provenance(grid))
    band = load("heldout_held_out_lag_correct_quick.json")  # the held-out suite's eventcv scenes
    if band:
        change = {r["scene"]: r["gap_db"] - r["pixel_lag"]["gap_off_db"] for r in band["scenes"]}
        parts.append(f"held out, its {len(change)} eventcv scenes (200 Hz; never tuned on): "
                     + ", ".join(f"{k} {v:+.2f}" for k, v in change.items()) + " dB")
        prov.append(provenance(band))
    if held:  # the detector `pixel_lag="auto"`, dropped after this run
        lagged = [r for r in held["scenes"] if r.get("pixel_lag") and r["pixel_lag"].get("corrected")]
        change = [r["gap_db"] - r["pixel_lag"]["gap_off_db"] for r in lagged]
        ideal = sum(r["simulator"] == "jaxdeblur" for r in lagged)
        parts.append(f"held out, the dropped detector (`auto`): corrected {len(lagged)} of {len(held['scenes'])} "
                     f"({ideal} of them ideal pixels)" + (f", gap change there {statistics.mean(change):+.2f} dB on "
                                                         f"average (worst {min(change):+.2f})" if lagged else ""))
        prov.append(provenance(held))
    return ("pixel lag: `--pixel-lag correct` (opt-in, for band-limited pixels; `bandwidth.md`)",
            "; ".join(parts), prov)


def row_deconvolution(quick):
    d = load("deconvolution.json", quick)
    if not d or not d.get("accuracy"):
        return None
    acc = d["accuracy"]
    test = {"astronaut", "brick", "camera"}

    def mean(sel, key):
        return sum(a[key] - a["input"] for a in sel) / max(len(sel), 1)

    parts, missed = [], []
    for noise, target in (("clean 16-bit", 10.0), ("0.01 8-bit", 7.0)):
        t = [a for a in acc if a["noise"] == noise and a["scene"] in test]
        o = [a for a in acc if a["noise"] == noise and a["scene"] not in test]
        parts.append(f"{noise}: Cho {mean(t, 'cho'):+.1f} dB mean on the test scenes, {mean(o, 'cho'):+.1f} on "
                     f"others; scikit-image `wiener` {mean(t, 'skimage_wiener_oracle'):+.1f}, "
                     f"`richardson_lucy` {mean(t, 'skimage_rl_best'):+.1f}")
        miss = [a for a in acc if a["noise"] == noise and a["cho"] - a["input"] < target]
        missed.append(f"input +{target:g} dB at {noise}: {len(acc) // 2 - len(miss)} of {len(acc) // 2} frames"
                      + (" (missed: " + ", ".join(f"{a['scene']} {a['pattern']} {a['path_px']:g} px "
                                                 f"{a['cho'] - a['input']:+.1f}" for a in miss) + ")" if miss else ""))
    text = "; ".join(parts) + ". Targets: " + "; ".join(missed)
    cmd, commit = provenance(d)
    return "deconvolution with the true kernel (`deconvolution.md`)", text, [
        (cmd or "python benchmarks/deconvolution.py", commit)]


def row_kernel(quick):
    b, k = load("bench.json", quick), load("kernel_estimation.json", quick)
    if not b and not k:
        return None
    parts, prov = [], []
    if b:
        sc = b["scene"]
        for r in b["rows"]:
            ke = r["kernel_estimation"]
            text = (f"{sc['sensor_size'][0]}x{sc['sensor_size'][1]} {sc['pattern']}, {r['events']:,} events: "
                    f"{1e3 * ke['steady_s']:.0f} ms steady"
                    + (f" (first call {ke['first_call_s']:.1f} s, warm-cache start {ke['warm_start_s']:.2f} s)"
                       if ke.get("warm_start_s") is not None else "")
                    + f", {100 * r['velocity_error_median']:.1f} % median velocity error")
            peer = r.get("eventcv") or {}
            if "steady_s" in peer:
                text += (f"; eventcv on the same windows {1e3 * peer['steady_s']:.0f} ms, "
                         f"{100 * peer['velocity_error_median']:.1f} % ({peer['steady_s'] / ke['steady_s']:.1f}x ours"
                         + (f"; no motion found in {peer['windows_without_motion']} of {peer['windows']} windows"
                            if peer.get("windows_without_motion") else "") + ")")
            elif "eventcv_over_ours" in r:
                text += f"; eventcv {r['eventcv_over_ours']:.1f}x ours (its accuracy not recorded; not warmed up)"
            parts.append(text)
        cmd, commit = provenance(b)
        prov.append((cmd or "jaxdeblur bench --json benchmarks/results/bench.json", commit))
    if k:
        rows = [r for r in k["rows"] if r["n_windows"] == 8]
        err = [100 * r["velocity_error"] for r in rows]
        if rows:
            parts.append(f"peer table, N = 8, {min(r['events'] for r in rows):,} to "
                         f"{max(r['events'] for r in rows):,} events: {min(err):.1f} to {max(err):.1f} % error")
        for p in (p for p in k.get("peers", []) if p["method"] == "eventcv"):
            t_peer = p.get("steady_s", p.get("time_s"))
            parts.append(f"{p['method']} at N = {p['n_windows']}, {p['events']:,} events: "
                         f"{t_peer / p['jaxdeblur_steady_s']:.1f}x our time, {100 * p['velocity_error']:.1f} % error "
                         f"(ours {100 * p['jaxdeblur_velocity_error']:.1f} %)")
        prov.append(provenance(k))
    return ("kernel estimation speed, 2 cores (`bench.md`, `kernel_estimation_table.md`)", "; ".join(parts),
            prov)


def row_streaming(quick):
    d = load("streaming.json", quick)
    if not d:
        return None
    s = d["summary"]
    text = (f"a {s['events'] / 1e6:.0f} M-event, {s['frames']}-frame recording streamed at "
            f"+{s['stream_peak_rss_increase_mb']:.0f} MB resident memory")
    if "whole" in s:
        text += f" (reading it whole: +{s['whole']['peak_rss_increase_mb'] / 1e3:.2f} GB)"
    cmd, commit = provenance(d)
    return "streaming (`streaming.md`)", text, [(cmd, commit)]


def row_scale(quick):
    c, dv, sw = load("cluster_quick.json"), load("devices.json", quick), load("sweep.json", quick)
    parts, prov = [], []
    if c:
        by = {r["workers"]: r["frames_per_s_warm"] for r in c["cluster"]}
        if 1 in by and 2 in by:
            parts.append(f"2 Dask workers {by[2] / by[1]:.1f}x one worker")
        prov.append(provenance(c))
    if dv:
        run = next((r for r in dv["runs"] if r["devices"] == 1), None)
        if run:
            parts.append(f"on one CPU device a batch of {run['frames']} frames runs at "
                         f"{run['estimate']['frames_per_s']:.2f} frames/s against "
                         f"{run['estimate_loop']['frames_per_s']:.2f} for a per-frame loop; deconvolution vmapped "
                         f"{run['deconvolve_vmap']['frames_per_s']:.2f} against "
                         f"{run['deconvolve_loop']['frames_per_s']:.2f} frames/s (so batches are used only to "
                         "shard over devices)")
        prov.append(provenance(dv))
    if sw and "grids" in sw:
        solve, host = sw["grids"][0], sw["grids"][1]
        parts.append(f"a {solve['points']}-point sweep of two solver settings runs at {solve['speedup']['staged']:.2f}x "
                     f"the speed of separate calls staged (vmapped {solve['speedup']['vmap']:.2f}x, `lax.map` "
                     f"{solve['speedup']['map']:.2f}x), one of a solver and a motion-decision setting at "
                     f"{host['speedup']['staged']:.2f}x")
        prov.append(provenance(sw))
    if not parts:
        return None
    return ("scale (`scale.md`)", "; ".join(parts), prov)


def row_sensitivity(quick):
    d = load("sensitivity.json", quick)
    if not d:
        return None
    rows = d["rows"]
    worst = {}
    for r in rows:
        if r["sweep"] in ("N", "T"):
            key = (r["sweep"], r["value"])
            worst[key] = min(worst.get(key, 1e9), r["psnr"] - r["oracle_wiener"])
    default = worst.get(("N", 8))
    others = [f"{k[0]} = {k[1]:g}" + (" D" if k[0] == "T" else "") for k, v in sorted(worst.items())
              if v >= -1.0 and k != ("N", 8)]
    scenes = sorted({r["scene"] for r in rows})
    best = max(worst, key=worst.get)
    text = (f"N = 8 windows of 1.25 D (the default): worst {default:+.2f} dB against the true kernel "
            f"(Wiener) over {len(scenes)} scenes; best worst case: {best[0]} = {best[1]:g}; other settings "
            f"within 1 dB on every scene: {', '.join(others) if others else 'none'}")
    return "sensitivity (`sensitivity.md`)", text, [provenance(d)]


def row_fusion(quick):
    g = load("fusion_gate.json")
    if not g:
        return None
    s = g["summary"]
    est_good = next((r for r in g.get("groups", []) if r.get("reference") == "estimated"
                     and r.get("neighbours") == "good"), None)
    text = (f"held-out sequences: {s['fusions']} fusions, gated losses over 0.2 dB: "
            f"{s['gated_losses_over_0.2_db']} (naive averaging: {s['naive_losses_over_0.2_db']}, worst "
            f"{s['naive_min_gain_db']:+.1f} dB); a neighbour used in {s['gated_used_any']} of {s['fusions']}, "
            f"mean gain there {s['gated_mean_gain_where_used_db']:+.2f} dB")
    if est_good:
        text += (f"; with estimated kernels and good neighbours, a neighbour used in "
                 f"{est_good['gated_used_any']} of {est_good['fusions']} fusions")
    return "fusion quality gate (`fusion_gate.md`)", text, [provenance(g)]


def row_joint(quick):
    bias, speed = load("joint_bias.json", quick), load("joint_speed.json", quick)
    parts, prov = [], []
    if bias:
        rows = bias["scenes"]
        med = lambda key: sorted(r[key] for r in rows)[len(rows) // 2]  # noqa: E731
        parts.append(f"fitted from the true path on {len(rows)} tuning scenes, median distance from it "
                     f"{med('raw_rms_px'):.3f} px at the raw event times, {med('step_centre_rms_px'):.3f} px at "
                     f"the step centres (what the route uses); every fit from the per-window start gains "
                     f"{100 * min(r['fit_gain_over_start'] for r in rows):.2f} to "
                     f"{100 * max(r['fit_gain_over_start'] for r in rows):.2f} % (gate: 3 %)")
        basins = sorted(k for k in rows[0] if k.startswith("basin_"))
        if basins:
            amps = [k[len("basin_"):-len("px_rms_px")] for k in basins]
            held = [sum(r[k] < 0.5 for r in rows) for k in basins]
            parts.append(f"started {', '.join(sorted(amps, key=float))} px rms off the true path, it ends within 0.5 px "
                         f"of it on {min(held)} to {max(held)} of {len(rows)}")
        prov.append(provenance(bias))
    if speed:
        for r in speed["rows"]:
            if r["trajectory"] == "joint":
                paper = next(p for p in speed["rows"] if p["events"] == r["events"] and p["trajectory"] == "paper")
                parts.append(f"{r['events']:,} events: {1e3 * r['steady_s']:.0f} ms steady, "
                             f"{r['steady_s'] / paper['steady_s']:.1f}x the paper route")
        prov.append(provenance(speed))
    if not parts:
        return None
    return ("joint trajectory route (`joint_bias.md`, `joint_speed.md`)", "; ".join(parts), prov)


def row_edge_agreement(quick):
    d = load("edge_agreement.json", quick)
    if not d:
        return None
    parts = []
    for name, s in d["summary"].items():
        parts.append(f"{name} frames: {s['worse_flagged']} of {s['worse_than_input']} restorations below the "
                     f"input's PSNR flagged, {s['better_flagged']} of {s['better']} above it flagged wrongly, "
                     f"rank correlation {s['spearman']:.2f}")
    return ("edge agreement, a no-reference score, against PSNR (`edge_agreement.md`)",
            "tuning scenes, true, estimated and wrong kernels: " + "; ".join(parts), [provenance(d)])


EDGE_CONDITIONS = ("clean/estimated", "clean/true", "noisy/estimated", "noisy/true")


def edge_prior_choice(summary: dict) -> str:
    """The tuning suite's strength by the rule of docs/calibration.md#event-edge-prior: the
    largest mean change over the four conditions among the strengths whose worst clean frame with
    the true kernel loses at most 0.1 dB."""
    betas = [k[len("edge_"):] for k in summary["clean/true"] if k.startswith("edge_")]
    ok = [b for b in betas if summary["clean/true"][f"edge_{b}"]["worst_db"] >= -0.1]
    return max(ok, key=lambda b: statistics.mean(summary[c][f"edge_{b}"]["mean_db"] for c in EDGE_CONDITIONS))


def row_edge_prior(quick):
    tuning, held = load("edge_prior_tuning.json", quick), load("edge_prior_held_out.json", quick)
    if not tuning or not held:
        return None
    beta = edge_prior_choice(tuning["summary"])
    parts = []
    for name, d in (("held out (never tuned on)", held), ("tuning", tuning)):
        s = d["summary"]
        cells = [f"{c} {s[c][f'edge_{beta}']['mean_db']:+.2f} (worst {s[c][f'edge_{beta}']['worst_db']:+.2f}; "
                 f"control `lam` x {1 + float(beta):g}: {s[c][f'lam_x{1 + float(beta):g}']['mean_db']:+.2f})"
                 for c in EDGE_CONDITIONS]
        parts.append(f"{name}, {s['clean/true']['scenes']} scenes: " + ", ".join(cells))
    h = held["summary"]
    on = (all(h[c][f"edge_{beta}"]["mean_db"] > 0 for c in EDGE_CONDITIONS)
          and h["clean/true"][f"edge_{beta}"]["worst_db"] >= -0.1)
    default = ("on by default" if on else f"default off (held out, clean frames with the true kernel lose up to "
               f"{-h['clean/true'][f'edge_{beta}']['worst_db']:.2f} dB on one scene; the rule allows 0.1)")
    t = h.get("time")
    timing = (f"; Cho with the edge prior {t['edge_over_plain_median']:.2f}x plain Cho's time, the edge map "
              f"{1e3 * t['edge_map_s_median']:.0f} ms" if t else "")
    return ("Cho's event edge prior, `--edge-prior` (`edge_prior_*.md`)",
            f"strength {beta} (chosen on the tuning suite), {default}; mean PSNR change against the plain prior, dB: "
            + "; ".join(parts) + timing, [provenance(held), provenance(tuning)])


def row_aps_noise(quick):
    tuning, held = load("aps_noise_tuning.json", quick), load("aps_noise_held_out.json", quick)
    if not tuning or not held:
        return None
    parts = []
    for name, d in (("held out", held), ("tuning", tuning)):
        s = d["summary"]
        parts.append(
            f"{name}, {s['aps/estimated']['scenes']} scenes: APS frames {s['aps/estimated']['mean_db']:+.2f} dB "
            f"mean with the estimated kernel (worst {s['aps/estimated']['worst_db']:+.2f}; removing the true "
            f"offsets {s['aps/estimated']['oracle_mean_db']:+.2f}; with the edge prior too "
            f"{s['aps/estimated']['with_edge_prior_mean_db']:+.2f}, worst {s['aps/estimated']['with_edge_prior_worst_db']:+.2f}; "
            f"below the input {s['aps/estimated']['below_input']['as_is']} / {s['aps/estimated']['below_input']['corrected']} / "
            f"{s['aps/estimated']['below_input']['corrected_edge']} of {s['aps/estimated']['scenes']} as is / corrected / both), "
            f"clean frames {s['clean/estimated']['mean_db']:+.2f} "
            f"(worst {min(s['clean/estimated']['worst_db'], s['clean/true']['worst_db']):+.2f} with either kernel), "
            f"Gaussian-noise frames {s['gaussian/estimated']['mean_db']:+.2f}")
    return ("column offsets of APS frames, `--column-noise remove` (`aps_noise_*.md`)",
            "Cho after removing the column offsets read off the frame, against the frame as it is (default off): "
            + "; ".join(parts), [provenance(held), provenance(tuning)])


FLAT_CONDITIONS = ("clean/estimated", "clean/true", "noisy/estimated", "saturated/estimated")


def row_flat_prior(quick):
    tuning, held = load("flat_prior_tuning.json", quick), load("flat_prior_held_out.json", quick)
    if not tuning:
        return None
    choice = tuning["summary"]["choice"]
    # The variant the tuning rule picked, or (none qualifying) the one with the largest
    # estimated-kernel gain there: reported on both suites.
    shown = choice["chosen"] or max(choice["verdicts"], key=lambda n: choice["verdicts"][n]["estimated_mean_db"])
    parts, prov = [], []
    for name, d in (("held out (never tuned on)", held), ("tuning", tuning)):
        if not d:
            continue
        s = d["summary"]
        cells = [f"{c} {s[c][shown]['mean_db']:+.2f} (worst {s[c][shown]['worst_db']:+.2f}; flat regions "
                 f"{s[c][shown]['flat_mean_db']:+.2f}, textured {s[c][shown]['textured_mean_db']:+.2f}; control `lam` x 2: "
                 f"{s[c]['lam_x2']['mean_db']:+.2f})" for c in FLAT_CONDITIONS]
        parts.append(f"{name}, {s['clean/true']['scenes']} scenes: " + ", ".join(cells))
        prov.append(provenance(d))
    default = (f"`{shown}` on by default" if choice["chosen"] else
               f"default off (no variant met the tuning rule); the best on tuning, `{shown}`")
    t = tuning["summary"].get("time")
    timing = f"; {t['flat_over_plain_median']:.2f}x plain Cho's time" if t else ""
    return ("Cho's flat-region prior, ringing suppression (`flat_prior_*.md`)",
            f"{default}; mean PSNR change against the plain prior, dB: " + "; ".join(parts) + timing, prov)


def row_recording(quick):
    d = load("recording.json", quick)
    if not d:
        return None
    one, two = d["modes"]["one at a time"], d["modes"]["two in flight"]
    same = "identical frames and reports" if d["identical_frames"] and d["identical_reports"] else "OUTPUTS DIFFER"
    return ("recording throughput on one CPU device (`recording.md`)",
            f"{d['frames']} simulated 346x260 frames, {d['events_per_exposure_mean'] / 1e3:.0f} k events per exposure, "
            f"Cho: {one['frames_per_s']:.2f} frames/s one at a time, {two['frames_per_s']:.2f} with two in flight "
            f"(`overlap`, the default; {d['speedup']:.2f}x), {same}; {d['psnr_in_mean']:.2f} -> "
            f"{d['psnr_out_mean']:.2f} dB mean", [provenance(d)])


def do_no_harm_choice(summary: dict) -> tuple[str | None, str | None]:
    """The tuning suite's choices by the rules of
    docs/calibration.md#do-no-harm-cho-with-draws-of-an-uncertain-kernel: the default candidate
    (at most 0.1 dB mean and 0.3 dB worst lost with the true kernel on clean frames, fewer
    restorations below the input than plain Cho; the fewest wins) or None, and the recommended
    length prior (the smallest `f` alone leaving no wrong kernel below the input) or None."""
    plain = summary["plain"]["below_input"]
    ok = [n for n, e in summary.items() if n not in ("plain", "oracle") and e["clean/true"]["mean_change"] >= -0.1
          and e["clean/true"]["worst_change"] >= -0.3 and e["below_input"] < plain]
    default = min(ok, key=lambda n: summary[n]["below_input"]) if ok else None
    alone = sorted((n for n in summary if n.startswith("no split")), key=lambda n: float(n.split("f=")[1]))
    recommended = next((n for n in alone if summary[n]["clean/wrong"]["below_input"] == 0), None)
    return default, recommended


def row_do_no_harm(quick):
    tuning, held = load("do_no_harm_tuning.json", quick), load("do_no_harm_held_out.json", quick)
    if not tuning or not held:
        return None
    default, rec = do_no_harm_choice(tuning["summary"])

    def cells(s, name):
        e, p = s[name], s["plain"]
        w = e["clean/wrong"]
        return (f"wrong kernels {w['below_input']} of {w['n']} below the input (plain Cho {p['clean/wrong']['below_input']}; "
                f"worst {w['worst_gain']:+.2f} dB, plain {p['clean/wrong']['worst_gain']:+.2f}), true kernel clean "
                f"{e['clean/true']['mean_change']:+.2f} (worst {e['clean/true']['worst_change']:+.2f}) and noisy "
                f"{e['noisy/true']['mean_change']:+.2f}, estimated kernel " + ", ".join(
                    f"{f} {e[f + '/estimated']['mean_change']:+.2f} (worst gain over the input "
                    f"{e[f + '/estimated']['worst_gain']:+.2f}, plain {p[f + '/estimated']['worst_gain']:+.2f})"
                    for f in ("clean", "noisy")))

    parts = []
    for suite, d in (("held out (never tuned on)", held), ("tuning", tuning)):
        s = d["summary"]
        n = len({r["scene"] for r in d["rows"]})
        line = f"{suite}, {n} scenes: " + (f"`{rec}`: " + cells(s, rec) + "; " if rec else "")
        line += "split-half alone: " + cells(s, "split-half, f=0") + "; oracle (the true error as draws): " + cells(s, "oracle")
        parts.append(line)
    if default is None:
        verdict = "default off (no setting keeps the true kernel within 0.1 dB on tuning's clean frames)"
    else:
        h = held["summary"][default]
        on = (h["clean/true"]["mean_change"] >= -0.1 and h["clean/true"]["worst_change"] >= -0.3
              and h["below_input"] < held["summary"]["plain"]["below_input"]
              and h["clean/estimated"]["mean_change"] >= 0 and h["noisy/estimated"]["mean_change"] >= 0)
        verdict = f"`{default}` {'on by default' if on else 'default off (held out fails the rule)'}"
    rows = held["rows"]
    split_x = statistics.median(r["split_s"] for r in rows) / statistics.median(r["kernel_s"] for r in rows)
    cho_x = statistics.median(r["cho_draws_s"] for r in rows) / statistics.median(r["cho_s"] for r in rows)
    return ("do no harm: Cho with draws of an uncertain kernel, `--kernel-uncertainty`, `--length-uncertainty` "
            "(`do_no_harm_*.md`)",
            f"{verdict}; recommended for kernels in doubt: {rec or 'none'} (chosen on tuning); PSNR change against "
            "plain Cho, dB: " + "; ".join(parts)
            + f"; time: split-half solves {split_x:.1f}x the kernel solve, Cho with draws {cho_x:.2f}x plain",
            [provenance(held), provenance(tuning)])


def row_rotation(quick):
    parts, prov = [], []
    for route in ("", "_joint"):
        for suite in ("held_out", "tuning"):
            d = load(f"rotation_{suite}{route}.json")
            if not d:
                continue
            rows = d["scenes"]
            med = lambda key: statistics.median(r[key] for r in rows)  # noqa: E731
            least = lambda key: min(r[key] for r in rows)  # noqa: E731
            name = suite.replace("_", "-")
            if route:
                kept = sum(r.get("joint", {}).get("kept", False) for r in rows)
                parts.append(
                    f"{name} on the joint route (`--trajectory joint`, one spline of the rotation): "
                    f"kernel field minus the true field median {med('field_gap_db'):+.2f} dB (worst "
                    f"{least('field_gap_db'):+.2f}), minus one kernel median {med('field_over_uniform_db'):+.2f} dB; "
                    f"fit kept on {kept} of {len(rows)}")
            else:
                auto = sum(r["auto_choice"] == "rotation" for r in rows)
                kept = sum(r["auto_choice"] == "translation" for r in d["uniform"])
                parts.append(
                    f"{name} ({len(rows)} turning scenes): kernel field minus one kernel median "
                    f"{med('field_over_uniform_db'):+.2f} dB (least {least('field_over_uniform_db'):+.2f}), "
                    f"minus the true field median {med('field_gap_db'):+.2f} dB (worst {least('field_gap_db'):+.2f}); "
                    f"`auto` chose rotation on {auto} of {len(rows)} and kept translation on {kept} of "
                    f"{len(d['uniform'])} translating scenes")
            prov.append(provenance(d))
    d = load("heldout_held_out_auto.json")
    if d:
        rows = d["scenes"]
        rot = [r for r in rows if r["motion_selection"]["chosen"] == "rotation"]
        held = {r["scene"]: r for r in (load("heldout_held_out.json") or {}).get("scenes", [])}
        cost = ", ".join(f"{r['scene']} {r['ours_psnr'] - held[r['scene']]['ours_psnr']:+.2f} dB"
                         for r in rot if r["scene"] in held)
        parts.append(f"`--motion auto` over the {len(rows)} translating held-out scenes: translation kept on "
                     f"{len(rows) - len(rot)} (unchanged), rotation chosen on {len(rot)}" + (f" ({cost})" if cost else ""))
        prov.append(provenance(d))
    if not parts:
        return None
    return ("rotational shake: kernel field against one kernel (`rotation_held_out.md`, `rotation_tuning.md`, "
            "`rotation_*_joint.md`, `heldout_held_out_auto.md`)", "; ".join(parts), prov)


ROWS = (row_table1, row_heldout, row_pixel_lag, row_deconvolution, row_kernel, row_streaming, row_scale,
        row_sensitivity, row_fusion, row_joint, row_edge_agreement, row_edge_prior, row_aps_noise,
        row_do_no_harm, row_flat_prior, row_recording,
        row_rotation)


def table(quick: bool = False) -> str:
    pkg = git("log", "-1", "--format=%h", "--", "jaxdeblur")
    lines = [
        f"Generated by `python scripts/reproduce.py{' --quick' if quick else ''}` from "
        f"`benchmarks/results/` (`jaxdeblur/` last changed in {pkg}). "
        "\"package changed since\": the figure predates a change to the files named and is due "
        "for a rerun.",
        "",
        "| benchmark | result | command (commit) |",
        "|---|---|---|",
    ]
    for fn in ROWS:
        row = fn(quick)
        if row:
            name, text, prov = row
            lines.append(f"| {name} | {text} | {source_cell(prov)} |")
    return "\n".join(lines)


def write_readme(text: str) -> bool:
    readme = README.read_text()
    if BEGIN not in readme or END not in readme:
        raise SystemExit(f"README.md has no {BEGIN} ... {END} markers")
    before, rest = readme.split(BEGIN, 1)
    _, after = rest.split(END, 1)
    new = before + BEGIN + "\n" + text + "\n" + END + after
    changed = new != readme
    README.write_text(new)
    return changed


def run(name: str, quick: bool) -> int:
    full, fast, _ = BENCHMARKS[name]
    argv = [sys.executable, *(fast if quick else full)]
    print(f"== {name}: {' '.join(argv[1:])}", flush=True)
    start = time.perf_counter()
    rc = subprocess.run(argv, cwd=REPO).returncode
    print(f"== {name}: exit {rc} after {time.perf_counter() - start:.0f} s", flush=True)
    return rc


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="quick modes; the table goes to readme_table_quick.md")
    ap.add_argument("--only", nargs="+", choices=sorted(BENCHMARKS), metavar="NAME",
                    help=f"run only these ({', '.join(BENCHMARKS)})")
    ap.add_argument("--table-only", action="store_true", help="regenerate the table, run nothing")
    ap.add_argument("--list", action="store_true", help="print the benchmarks and their commands")
    args = ap.parse_args()
    if args.list:
        for name, (full, fast, _) in BENCHMARKS.items():
            print(f"{name:18s} python {' '.join(full)}\n{'':18s} python {' '.join(fast)}  (--quick)")
        return 0
    failed = []
    if not args.table_only:
        for name in args.only or list(BENCHMARKS):
            if run(name, args.quick):
                failed.append(name)
    text = table(args.quick)
    if args.quick:
        out = RESULTS / "readme_table_quick.md"
        out.write_text("# README table from the quick runs (not the README's figures)\n\n" + text + "\n")
        print(text, "\nwrote", out)
    else:
        changed = write_readme(text)
        print(text, "\nREADME.md", "updated" if changed else "unchanged")
    if failed:
        print("failed:", ", ".join(failed), file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
