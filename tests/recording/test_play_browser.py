"""`normsim play` in a real browser: Playwright drives headless Chromium through one episode of the party.

Runs where Playwright (``pip install 'normsim[test]'``) and a Chromium are found (Debian's
``chromium`` package, or ``NORMSIM_CHROMIUM=/path``); skipped with the reason otherwise.
``NORMSIM_PLAY_SCREENSHOT=FILE.png`` also saves the page, with the violation on it, there
(docs/results/play.png was made so).
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from normsim.demos import load_demonstrations
from paths import ROOT
from play_plan import VIOLATION, violating_plan


def _chromium() -> str | None:
    for candidate in (os.environ.get("NORMSIM_CHROMIUM"), "/usr/bin/chromium", shutil.which("chromium"),
                      shutil.which("chromium-browser")):
        if candidate and Path(candidate).exists():
            return candidate
    return None


def test_one_episode_in_the_browser(tmp_path):
    sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright is not installed (pip install playwright)")
    chromium = _chromium()
    if chromium is None:
        pytest.skip("no Chromium found (apt-get install chromium, or set NORMSIM_CHROMIUM)")
    path = tmp_path / "people.npz"
    keys, until, actions = violating_plan(0)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    server = subprocess.Popen([sys.executable, "-m", "normsim.cli", "play", "cocktail_party", "--objects", "2",
                               "--record", str(path), "--episodes", "1", "--port", "0"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        url = re.search(r"http://127\.0\.0\.1:\d+/", server.stdout.readline()).group(0)
        with sync_api.sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=chromium, headless=True, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1100, "height": 720})
            page.goto(url)
            page.wait_for_function("document.getElementById('episode').textContent.startsWith('episode 0')")
            page.keyboard.press("q")  # no action: said on the page, nothing happens
            page.wait_for_function("document.getElementById('message').textContent.includes(\"key 'q' is no action\")")
            for key in keys[:until]:
                page.keyboard.press(key)
            page.wait_for_selector(f"#events div.violated:has-text('{VIOLATION}')", timeout=60_000)
            page.wait_for_function(f"document.getElementById('frame').dataset.t == '{until}' && "
                                   "document.getElementById('frame').complete", timeout=60_000)
            shot = Path(os.environ.get("NORMSIM_PLAY_SCREENSHOT") or tmp_path / "play.png")
            page.screenshot(path=str(shot))
            for key in keys[until:]:
                page.keyboard.press(key)
            page.wait_for_function("document.getElementById('message').textContent.startsWith('episode finished and saved')",
                                   timeout=60_000)
            assert "avoid_failure_rate" in page.inner_text("#metrics")
            browser.close()
        assert server.wait(timeout=60) == 0  # --episodes 1: the server stops once it is saved
    finally:
        if server.poll() is None:
            server.kill()
    demos = load_demonstrations(path)
    assert demos.n_episodes == 1 and demos.actions.tolist() == actions and demos.provenance["made_by"] == "human"
