"""uvms log report's page and a run's replay.html, opened in headless Chromium (Debian's
chromium, which the set-up installs): they render their figures and raise no error."""

import re
import shutil
import subprocess

import numpy as np
import pytest

from sims.cli import main

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None,
    reason="no chromium on this machine: `make setup` installs Debian's chromium with "
    "apt-get (as root or with sudo); without it these pages are not opened",
)
# read at load: a --virtual-time-budget stalls Chromium for minutes on an animated WebGL page
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
         "--enable-logging=stderr", "--v=0"]  # fmt: skip


def _open(url: str, tmp_path, name: str):
    """(the DOM after the page's scripts ran, the browser's console log, the screenshot)."""
    dom = subprocess.run([CHROMIUM, *FLAGS, "--dump-dom", url], capture_output=True,
                         text=True, timeout=120)  # fmt: skip
    shot = tmp_path / f"{name}.png"
    subprocess.run([CHROMIUM, *FLAGS, f"--screenshot={shot}", "--window-size=1280,1600", url],
                   capture_output=True, timeout=120)  # fmt: skip
    return dom.stdout, dom.stderr, shot


def _page_errors(console: str) -> list:
    return [line for line in console.splitlines()
            if "CONSOLE" in line and re.search(r"Uncaught|Error|Failed to load", line)
            and "GL Driver Message" not in line]  # fmt: skip


def _not_blank(png, min_std=10.0) -> bool:
    from PIL import Image

    a = np.asarray(Image.open(png).convert("L"), float)
    return a.std() > min_std


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("sk")
    assert main(["sim", "station-keep", "--out", str(out), "--duration", "6", "--no-plots"]) == 0
    return out


def test_a_run_report_renders_every_figure_and_raises_no_error(run_dir, tmp_path):
    page = tmp_path / "report.html"
    assert main(["log", "report", str(run_dir), "--out", str(page)]) == 0
    text = page.read_text()
    assert "http://" not in text.replace("http://www.w3.org", "")  # no external asset
    dom, console, shot = _open(page.as_uri(), tmp_path, "report")
    m = re.search(r"report: (\d+) of (\d+) figures rendered", dom)
    assert m and m.group(1) == m.group(2) and int(m.group(2)) >= 2, dom[:400]
    assert "position_error_m_rms" in dom
    assert not _page_errors(console), _page_errors(console)
    assert _not_blank(shot)


def test_replay_html_opens_and_draws_the_scene_without_an_error(run_dir, tmp_path):
    dom, console, shot = _open((run_dir / "replay.html").as_uri(), tmp_path, "replay")
    assert "<canvas" in dom  # Meshcat made its WebGL canvas
    assert not _page_errors(console), _page_errors(console)
    assert _not_blank(shot, min_std=3.0)
