"""The wheel ships the scenarios and norms, and a bare name finds the working folder's file first, then the shipped one."""
from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from normsim.ontology import load_scenario
from normsim.ontology import scenarios as scenario_files

from paths import ROOT

SHIPPED = ("scenarios", "norms")
SOURCE = ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md", "normsim", *SHIPPED)


def _build_wheel(tmp_path: Path) -> Path:
    """A wheel built from a copy of the source (no stale build/ of the checkout, nothing written into it)."""
    tree = tmp_path / "src"
    for name in SOURCE:
        source = ROOT / name
        if source.is_dir():
            shutil.copytree(source, tree / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            tree.mkdir(exist_ok=True)
            shutil.copy2(source, tree / name)
    command = [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(tmp_path / "dist"), str(tree)]
    subprocess.run(command, check=True, capture_output=True, text=True, timeout=600)
    (wheel,) = (tmp_path / "dist").glob("normsim-*.whl")
    return wheel


def test_the_wheel_lists_every_shipped_yaml(tmp_path):
    pytest.importorskip("setuptools")
    names = set(zipfile.ZipFile(_build_wheel(tmp_path)).namelist())
    expected = {f"normsim/_data/{folder}/{path.name}" for folder in SHIPPED for path in (ROOT / folder).glob("*.yaml")}
    assert len(expected) >= 6  # three scenarios, three norm files today
    assert expected <= names, f"missing from the wheel: {sorted(expected - names)}"


def test_installed_data_is_found_through_importlib_resources(tmp_path, monkeypatch):
    """Laid out as a wheel installs it: normsim/_data/{scenarios,norms}; a bare name loads from there."""
    package = tmp_path / "site" / "normsim"
    for folder in SHIPPED:
        shutil.copytree(ROOT / folder, package / "_data" / folder)
    monkeypatch.setattr("importlib.resources.files", lambda name: package)
    monkeypatch.setattr(scenario_files, "REPO_ROOT", tmp_path / "nowhere")  # no source tree to fall back on
    monkeypatch.chdir(tmp_path)
    assert scenario_files.shipped_root() == package / "_data"
    scenario = load_scenario("cocktail_party")
    assert scenario.source_path == (package / "_data" / "scenarios" / "cocktail_party.yaml").resolve()
    assert scenario.norms_path.resolve() == (package / "_data" / "norms" / "cocktail_party.yaml").resolve()
    assert scenario_files.known_scenarios() == sorted(p.stem for p in (ROOT / "scenarios").glob("*.yaml"))


def test_a_name_finds_the_working_folder_first(tmp_path, monkeypatch):
    local = tmp_path / "scenarios" / "cocktail_party.yaml"
    local.parent.mkdir()
    text = (ROOT / "scenarios" / "cocktail_party.yaml").read_text().replace("gamma: 0.95", "gamma: 0.9")
    local.write_text(text.replace("../norms/cocktail_party.yaml", str(ROOT / "norms" / "cocktail_party.yaml")))
    monkeypatch.chdir(tmp_path)
    assert load_scenario("cocktail_party").gamma == 0.9
    assert load_scenario("marathon").source_path == (ROOT / "scenarios" / "marathon.yaml").resolve()  # then the shipped
