"""End to end through the console script: the README's first command (`jaxdeblur demo`) and
`jaxdeblur deblur --method edi` on the scene the demo writes, each in its own process."""

import json
import re
import subprocess
import sys

import pytest

import jaxdeblur

pytestmark = pytest.mark.slow


def _image(path):
    return jaxdeblur.read_image(path)[0]


def _cli(*args, cwd):
    out = subprocess.run([sys.executable, "-m", "jaxdeblur.cli", *args], capture_output=True, text=True,
                         cwd=cwd, timeout=600)
    assert out.returncode == 0, out.stderr
    return out.stdout


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    d = tmp_path_factory.mktemp("demo")
    stdout = _cli("demo", "--out-dir", str(d / "demo_out"), cwd=d)
    return d / "demo_out", stdout


def test_demo_prints_and_writes_its_psnr_gain(demo):
    out, stdout = demo
    m = re.search(r"input ([0-9.]+) dB / [0-9.]+, deblurred ([0-9.]+) dB", stdout)
    assert m, stdout
    before, after = float(m[1]), float(m[2])
    # Measured: input 17.07 dB, deblurred 31.97 dB (a 14.9 dB gain).
    assert after - before > 10.0
    for name in ("deblurred.png", "kernel.npy", "report.json", "figure.png", "blurred.png", "sharp.png"):
        assert (out / name).is_file(), name
    sharp = _image(out / "sharp.png")
    result = _image(out / "deblurred.png")
    assert jaxdeblur.psnr(sharp, result) == pytest.approx(after, abs=0.05)  # the 16-bit PNG written
    report = json.loads((out / "report.json").read_text())
    assert report["inputs"]["pattern"] == "circle" and report["parameters"]["method"] == "ours"
    meta = json.loads((out / "meta.json").read_text())
    assert report["exposure_s"] == pytest.approx([meta["t_begin"], meta["t_end"]])


def test_edi_end_to_end_on_the_demo_scene(demo, tmp_path):
    out, _ = demo
    meta = json.loads((out / "meta.json").read_text())
    _cli("deblur", "--events", str(out / meta["events_file"]), "--frame", str(out / "blurred.png"),
         "--exposure", str(meta["t_begin"]), str(meta["t_end"]), "--method", "edi",
         "--out", str(tmp_path / "edi.png"), cwd=tmp_path)
    sharp = _image(out / "sharp.png")
    gain = jaxdeblur.psnr(sharp, _image(tmp_path / "edi.png")) - jaxdeblur.psnr(
        sharp, _image(out / "blurred.png"))
    # Measured: EDI gains 1.46 dB on this scene.
    assert gain > 0.7
