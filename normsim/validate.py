"""``normsim validate``: check norm and scenario files and say what each one holds.

A scenario file is checked whole: its declaration, its norm file against the vocabulary
it declares, and every static expression (``applies``, ``target``, reward features,
activation inputs) evaluated on every cell of its world. A norm file alone is checked for
its schema and syntax; with ``--scenario`` it is checked as that scenario's norm file.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

from normsim.errors import NormsimError, OntologyError, bounded
import numpy as np

from normsim.ontology.norms import NormSet, conflict_warnings, norms_from_doc
from normsim.ontology.scenarios import Scenario, load_scenario, scenario_from_doc
from normsim.ontology.yamlio import load_yaml

YAML_SUFFIXES = (".yaml", ".yml")


@dataclass
class Validation:
    """What ``normsim validate`` found: summary lines (one per good file), problem lines
    (``FILE:LINE:COL: field: message``) and warning lines (``FILE:LINE:COL: warning: ...``)."""

    summaries: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def validate(paths: list[str], scenario: str | None = None) -> Validation:
    """Check every file; ``scenario`` (a name or path): norm files are checked as that scenario's norms."""
    found = Validation()
    alone: list[tuple[int, Path]] = []  # norm files checked without a vocabulary: (summary index, path)
    named: set[Path] = set()  # norm files of the scenarios checked here (their names were checked there)
    for file in _expand(paths, found.problems):
        try:
            summary, warnings, norms, unchecked = _validate_file(file, scenario)
        except NormsimError as exc:
            found.problems += [str(p) for p in exc.flatten()]
            continue
        if norms is not None:
            named.add(norms)
        if unchecked is not None:
            alone.append((len(found.summaries), unchecked))
        found.summaries.append(summary)
        found.warnings += [w for w in warnings if w not in found.warnings]  # a norm file shared by two scenarios warns once
    for index, path in alone:
        if path not in named:
            found.summaries[index] += "; names and types not checked (no scenario here uses it: pass --scenario)"
    return found


def validate_paths(paths: list[str], scenario: str | None = None) -> tuple[list[str], list[str]]:
    """Summary lines and problem lines (``validate(...)`` without its warnings)."""
    found = validate(paths, scenario)
    return found.summaries, found.problems


def main_validate(paths: list[str], scenario: str | None = None, strict: bool = False) -> int:
    """Print summaries to stdout, problems and warnings to stderr; 0 if every file is good, else 2
    (``strict``: warnings count as problems)."""
    found = validate(paths, scenario)
    for line in found.summaries:
        print(line)
    for line in bounded(found.problems + found.warnings):
        print(line, file=sys.stderr)
    return 2 if found.problems or (strict and found.warnings) else 0


def _expand(paths: list[str], problems: list[str]) -> list[str]:
    """Files as given; folders as their YAML files, sorted."""
    if not paths:
        problems.append("validate: give norm or scenario files, or folders of them")
    files = []
    for given in paths:
        path = Path(given)
        if path.is_dir():
            # every *.yaml but folders: a FIFO, a device or a symlink loop is reported by the loader, not skipped
            found = sorted(p for p in path.iterdir() if p.suffix in YAML_SUFFIXES and not p.is_dir())
            files += [str(p) for p in found]
            if not found:
                problems.append(f"{given}: no .yaml or .yml files in this folder")
        elif path.exists() or path.is_symlink():
            files.append(given)
        else:
            problems.append(f"{given}: no such file or folder")
    return files


def _validate_file(file: str, scenario: str | None) -> tuple[str, list[str], Path | None, Path | None]:
    """The summary, the warnings, the norm file checked with a scenario's vocabulary, and a norm file
    checked alone (its names and types unchecked)."""
    doc = load_yaml(file)
    data = doc.data if isinstance(doc.data, dict) else {}
    if "entities" in data:
        world = _built(scenario_from_doc(doc))
        return _scenario_summary(file, world), _world_warnings(world), world.scenario.norms_path.resolve(), None
    if "norms" in data:
        if scenario is None:
            norm_set = norms_from_doc(doc)
            return _norms_summary(file, norm_set), conflict_warnings(norm_set), None, Path(file).resolve()
        built = _built(load_scenario(scenario, {"norms": str(Path(file).resolve())}))
        summary = _norms_summary(file, built.norm_set) + f", as the norms of {built.scenario.name}"
        return summary, _world_warnings(built), Path(file).resolve(), None
    line, col = doc.positions.locate(())
    raise OntologyError("neither a norm file (no `norms:`) nor a scenario (no `entities:`)", file=file, line=line, col=col)


def _built(scenario: Scenario):
    """The scenario's world, as every command builds it (an `engine:` must be installed): every static
    expression evaluated on every cell (errors name their place)."""
    from normsim.worlds import make_world  # numpy-only tables; the env is not built

    world = make_world(scenario)
    world.targets, world.activation_size  # noqa: B018  (evaluated for their checks)
    world.places.check_every_place()  # the rows that follow a moving entity, with it on every cell
    return world


def _world_warnings(world) -> list[str]:
    """Conflict warnings with the world's targets: instances of the two norms that share target cells."""
    blocks = dict(world.norm_blocks)

    def overlap(o: int, p: int, same_entity_too: bool) -> bool:
        shared = world.target_overlap[blocks[o], blocks[p]]
        if not same_entity_too and shared.shape[0] == shared.shape[1]:
            shared = shared & ~np.eye(len(shared), dtype=bool)  # one entity's two instances are never active together
        return bool(shared.any())

    return conflict_warnings(world.norm_set, overlap)


def _norms_summary(file: str, norm_set: NormSet) -> str:
    listed = ", ".join(f"{norm.id} {norm.modality}" for norm in norm_set.norms)
    return f"{file}: {len(norm_set.norms)} norm{'s' if len(norm_set.norms) != 1 else ''} ({listed})"


def _scenario_summary(file: str, world) -> str:
    scenario = world.scenario
    kinds = ", ".join(k.describe() for k in world.kinds.values())
    # K + 1 reward functions: the domain task, then one per norm instance.
    return f"{file}: scenario {scenario.name}, {kinds}, {len(world.rewards)} reward functions"
