"""Helpers the benchmark scripts share: the commit, the machine, and process memory."""

import os
import pathlib
import platform
import subprocess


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
