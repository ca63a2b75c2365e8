"""``normsim validate``: check norm and scenario files and say what each one holds."""
from __future__ import annotations

import sys
from pathlib import Path

from normsim.errors import NormsimError, OntologyError, bounded
from normsim.ontology.norms import NormSet, norms_from_doc
from normsim.ontology.scenarios import Scenario, scenario_from_doc
from normsim.ontology.yamlio import load_yaml

YAML_SUFFIXES = (".yaml", ".yml")


def validate_paths(paths: list[str]) -> tuple[list[str], list[str]]:
    """Summary lines (one per good file) and problem lines (``FILE:LINE:COL: field: message``)."""
    summaries: list[str] = []
    problems: list[str] = []
    for file in _expand(paths, problems):
        try:
            summaries.append(_validate_file(file))
        except NormsimError as exc:
            problems += [str(p) for p in exc.flatten()]
    return summaries, problems


def main_validate(paths: list[str]) -> int:
    """Print summaries to stdout and problems to stderr; 0 if every file is good, else 2."""
    summaries, problems = validate_paths(paths)
    for line in summaries:
        print(line)
    for line in bounded(problems):
        print(line, file=sys.stderr)
    return 2 if problems else 0


def _expand(paths: list[str], problems: list[str]) -> list[str]:
    """Files as given; folders as their YAML files, sorted."""
    if not paths:
        problems.append("validate: give norm or scenario files, or folders of them")
    files = []
    for given in paths:
        path = Path(given)
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.suffix in YAML_SUFFIXES and p.is_file())
            files += [str(p) for p in found]
            if not found:
                problems.append(f"{given}: no .yaml or .yml files in this folder")
        elif path.exists():
            files.append(given)
        else:
            problems.append(f"{given}: no such file or folder")
    return files


def _validate_file(file: str) -> str:
    doc = load_yaml(file)
    data = doc.data if isinstance(doc.data, dict) else {}
    if "world" in data:
        return _scenario_summary(file, scenario_from_doc(doc))
    if "norms" in data:
        return _norms_summary(file, norms_from_doc(doc))
    line, col = doc.positions.locate(())
    raise OntologyError("neither a norm file (no `norms:`) nor a scenario (no `world:`)", file=file, line=line, col=col)


def _norms_summary(file: str, norm_set: NormSet) -> str:
    listed = ", ".join(f"{norm.id} {norm.modality}" for norm in norm_set.norms)
    return f"{file}: {len(norm_set.norms)} norm{'s' if len(norm_set.norms) != 1 else ''} ({listed})"


def _scenario_summary(file: str, scenario: Scenario) -> str:
    kinds = "/".join(scenario.entities) or "objects"
    # K + 1 reward functions: the domain task, then one per norm instance.
    rewards = 1 + len(scenario.load_norms().norms) * scenario.objects
    return f"{file}: scenario {scenario.name}, world {scenario.world}, {scenario.objects} {kinds}, {rewards} reward functions"
