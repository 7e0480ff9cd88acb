"""The public surface of docs/contract.md: names exist, optional arguments are keyword-only."""

import inspect

import pytest

import jaxdeblur

PUBLIC = [
    "Events", "read_events", "read_frames", "write_events", "read_image", "write_image",
    "estimate_kernel", "KernelConfig", "KernelEstimate", "deconvolve", "deblur", "DeblurConfig",
    "DeblurResult", "simulate", "psnr", "ssim", "InputError", "fuse", "open_recording", "write_recording",
    "simulate_sequence", "deblur_recording", "deblur_batch", "estimate_kernels", "deconvolve_batch",
    "deblur_recordings",
]


@pytest.mark.parametrize("name", PUBLIC)
def test_public_name_exists(name):
    assert hasattr(jaxdeblur, name), f"jaxdeblur.{name} disappeared from the public API"


@pytest.mark.parametrize(
    "func, positional",
    [
        ("read_events", ["path"]),
        ("write_events", ["path", "events"]),
        ("estimate_kernel", ["events", "t_begin", "t_end"]),
        ("deconvolve", ["image", "kernel"]),
        ("deblur", ["events", "frame", "t_begin", "t_end"]),
        ("simulate", ["image", "pattern"]),
    ],
)
def test_optional_arguments_are_keyword_only(func, positional):
    params = inspect.signature(getattr(jaxdeblur, func)).parameters.values()
    names = [p.name for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    assert names == positional


def test_importing_runs_no_jax_operation():
    """Configs built at import (default arguments) must not start a JAX backend: a caller can
    still choose its devices afterwards (e.g. `jax_num_cpu_devices` for sharding on a CPU)."""
    import subprocess
    import sys

    code = ("import jaxdeblur, jaxdeblur.cli, jaxdeblur.cluster, jax; "
            "jax.config.update('jax_num_cpu_devices', 3); print(len(jax.devices()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "3"
