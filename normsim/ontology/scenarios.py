"""Scenario files: the model, name lookup, ``--set`` overrides, and the world-specific checks."""
from __future__ import annotations

import copy
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Annotated, Any

import pydantic
from pydantic import Field, PrivateAttr, ValidationError, model_validator

from normsim.errors import NormsimError, OntologyError
from normsim.ontology.expressions import WORLDS, CompiledExpression, Vocabulary, WorldSchema, compile_expression
from normsim.ontology.expressions import hint
from normsim.ontology.norms import FrozenModel, Located, NormSet, field_name, load_norms, validation_problems
from normsim.ontology.yamlio import NodePath, Pos, PositionMap, YamlDoc, dump_yaml, load_yaml, parse_yaml

# normsim/ontology/scenarios.py -> the repository root (the same as Path(normsim.__file__).parents[1]).
REPO_ROOT = Path(__file__).resolve().parents[2]
OVERRIDE = "<override>"
_FEATURE_RESULTS = (bool, int, float)

Cell = tuple[int, int]


class Grid(FrozenModel):
    width: int = Field(ge=1)
    height: int = Field(ge=1)


class RobotSpec(FrozenModel):
    start: Cell


FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


class Domain(FrozenModel):
    """The domain task: its goal cells and its reward.

    ``reward`` is either a number, paid on the goal cells, or weights on named
    (not per-entity) reward features, e.g. ``{at_goal: 3, progress: 3}``.
    """

    goal: tuple[Cell, ...] = Field(min_length=1)
    reward: FiniteFloat | dict[str, FiniteFloat]
    terminal: bool = True


class RewardFeature(FrozenModel):
    """One entry of phi(s); with ``for_each`` one feature per entity of that kind."""

    name: str
    value: str
    for_each: str | None = None


class DemonstrationCounts(FrozenModel):
    train: int = Field(ge=1)
    test: int = Field(ge=1)


class Scenario(FrozenModel):
    """A world, its norm file and every setting of one experiment."""

    name: str
    world: str
    norms: str
    objects: int = Field(ge=1)
    grid: Grid
    actions: tuple[str, ...] = Field(min_length=1)
    robot: RobotSpec
    domain: Domain
    gamma: float = Field(gt=0, lt=1)
    beta: float = Field(gt=0, allow_inf_nan=False)
    expert_beta: float = Field(gt=0, allow_inf_nan=False)
    horizon: int = Field(ge=1)
    entities: dict[str, tuple[Cell, ...]]
    humans: dict[str, dict[str, Any]]
    reward_features: tuple[RewardFeature, ...] = Field(min_length=1)
    demonstrations: DemonstrationCounts
    _source: Path | None = PrivateAttr(default=None)
    _file: str | None = PrivateAttr(default=None)
    _norm_set: NormSet | None = PrivateAttr(default=None)
    _humans_config: pydantic.BaseModel | None = PrivateAttr(default=None)
    _features: dict[int, CompiledExpression] = PrivateAttr(default_factory=dict)
    _overrides: dict[str, Any] = PrivateAttr(default_factory=dict)
    _where: _Where | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        problems = self._outside_cells() + _duplicates(self.actions, ("actions",), "action")
        problems += _duplicates([f.name for f in self.reward_features], ("reward_features",), "feature name", "name")
        for index, feature in enumerate(self.reward_features):
            if feature.for_each is not None and feature.for_each not in self.entities:
                kinds = ", ".join(self.entities) or "none"
                message = f"'{feature.for_each}' is not an entity kind of this scenario (kinds: {kinds}){hint(feature.for_each, self.entities)}"
                problems.append((("reward_features", index, "for_each"), message))
        if isinstance(self.domain.reward, dict):
            shared = [f.name for f in self.reward_features if f.for_each is None]
            for name in self.domain.reward:
                if name not in shared:
                    message = f"'{name}' is not a reward feature without for_each (features: {', '.join(shared)}){hint(name, shared)}"
                    problems.append((("domain", "reward", name), message))
        if problems:
            raise Located(problems)
        return self

    def _outside_cells(self) -> list[tuple[NodePath, str]]:
        cells: list[tuple[NodePath, Cell]] = [(("robot", "start"), self.robot.start)]
        cells += [(("domain", "goal", i), cell) for i, cell in enumerate(self.domain.goal)]
        cells += [(("entities", kind, i), cell) for kind, group in self.entities.items() for i, cell in enumerate(group)]
        width, height = self.grid.width, self.grid.height
        return [
            (path, f"cell ({x}, {y}) is outside the {width} x {height} grid (0 <= x < {width}, 0 <= y < {height})")
            for path, (x, y) in cells
            if not (0 <= x < width and 0 <= y < height)
        ]

    @property
    def source_path(self) -> Path | None:
        """The scenario file this was loaded from (absolute)."""
        return self._source

    def error(self, path: NodePath, message: str) -> OntologyError:
        """An error about the value at ``path`` (``("actions", 2)``), at its place in the file (or ``<override>``)."""
        if self._where is None:
            return OntologyError(message, file=self._file, field=field_name(path))
        return _error(path, message, self._where)

    @property
    def overrides(self) -> dict[str, Any]:
        """The ``--set`` overrides applied on top of the file, as given."""
        return dict(self._overrides)

    @property
    def norms_path(self) -> Path:
        """The norm file, resolved against the scenario file's folder."""
        base = self._source.parent if self._source is not None else Path.cwd()
        return (base / self.norms).resolve()

    def _norms_file(self) -> str:
        """The norm file as errors name it: beside the scenario's name as the user gave it."""
        if self._file is None:
            return str(self.norms_path)
        return os.path.normpath(os.path.join(os.path.dirname(self._file), self.norms))

    @property
    def world_schema(self) -> WorldSchema:
        if self.world not in WORLDS:
            raise OntologyError(_unknown_world(self.world), file=self._file, field="world")
        return WORLDS[self.world]

    @property
    def humans_config(self) -> pydantic.BaseModel | None:
        """``humans:`` as validated by the world's model (None if the world has none)."""
        model = self.world_schema.humans
        if self._humans_config is None and model is not None:
            try:
                self._humans_config = model.model_validate(self.humans)
            except ValidationError as exc:
                problems = validation_problems(exc, model, lambda path: (self._file, None, None), prefix=("humans",))
                raise OntologyError("invalid humans settings", problems=problems) from None
        return self._humans_config

    def load_norms(self) -> NormSet:
        """The scenario's norms, checked against its world and entity kinds."""
        if self._norm_set is None:
            vocabulary = WORLDS[self.world].vocabulary if self.world in WORLDS else None
            self._norm_set = load_norms(self._norms_file(), vocabulary, tuple(self.entities))
        return self._norm_set

    def compiled_feature(self, feature: int | str) -> CompiledExpression:
        """The compiled ``value`` of a reward feature given by position or name."""
        names = [f.name for f in self.reward_features]
        index = names.index(feature) if isinstance(feature, str) else feature
        if index not in self._features:
            vocabulary = WORLDS[self.world].vocabulary if self.world in WORLDS else None
            self._features[index] = _compile_feature(self, index, vocabulary, lambda path: (self._file, None))
        return self._features[index]

    def resolved_yaml(self) -> str:
        """The effective scenario (overrides applied) as YAML, for provenance."""
        return dump_yaml(self.model_dump(mode="json"))


def _duplicates(values: list[str] | tuple[str, ...], path: NodePath, what: str, member: str | None = None) -> list[tuple[NodePath, str]]:
    seen: set[str] = set()
    problems = []
    for index, value in enumerate(values):
        if value in seen:
            problems.append((path + (index,) + ((member,) if member else ()), f"duplicate {what} '{value}'"))
        seen.add(value)
    return problems


def _unknown_world(world: str) -> str:
    known = ", ".join(sorted(WORLDS)) or "none registered"
    return f"unknown world '{world}' (known: {known}){hint(world, WORLDS)}"


def find_scenario(name_or_path: str | os.PathLike[str]) -> Path:
    """An existing path as is; a bare name as ``scenarios/<name>.yaml`` here, then in the repository."""
    given = Path(name_or_path)
    if given.is_file():
        return given
    if given.suffix or len(given.parts) != 1:
        raise OntologyError("no such scenario file", file=str(given))
    roots = (Path.cwd(), REPO_ROOT)
    for root in roots:
        candidate = root / "scenarios" / f"{given}.yaml"
        if candidate.is_file():
            return candidate
    known = sorted({p.stem for root in roots for p in (root / "scenarios").glob("*.yaml")})
    looked = " and ".join(str(root / "scenarios") for root in roots)
    raise OntologyError(f"no scenario '{given}' in {looked} (known: {', '.join(known) or 'none'}){hint(str(given), known)}")


def load_scenario(name_or_path: str | os.PathLike[str], overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Load a scenario by name or path, apply ``--set`` overrides, and check it with its world and norms."""
    return scenario_from_doc(load_yaml(_display(find_scenario(name_or_path))), overrides)


def _display(path: Path) -> str:
    """A path as short as it is unambiguous: relative to the current folder when inside it."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve())) if path.is_absolute() else str(path)
    except ValueError:
        return str(path)


def scenario_from_doc(doc: YamlDoc, overrides: Mapping[str, Any] | None = None) -> Scenario:
    if not isinstance(doc.data, dict):
        line, col = doc.positions.locate(())
        raise OntologyError("a scenario file is a mapping with a `world:`", file=doc.file, line=line, col=col)
    data = copy.deepcopy(doc.data)
    where = _Where(doc.file, doc.positions, apply_overrides(data, overrides or {}, doc.file))
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        raise OntologyError("invalid scenario", problems=validation_problems(exc, Scenario, where.locate)) from None
    scenario._source, scenario._file = Path(doc.file).resolve(), doc.file
    scenario._overrides = dict(overrides or {})
    scenario._where = where
    problems = _check_with_world(scenario, where)
    if problems:
        raise OntologyError("invalid scenario", problems=problems)
    return scenario


class _Where:
    """Positions in the scenario file, except for overridden values, which come from ``<override>``."""

    def __init__(self, file: str, positions: PositionMap, overridden: list[NodePath]) -> None:
        self.file, self.positions, self.overridden = file, positions, overridden

    def is_overridden(self, path: NodePath) -> bool:
        return any(path[: len(done)] == done for done in self.overridden)

    def locate(self, path: NodePath) -> tuple[str | None, int | None, int | None]:
        if self.is_overridden(path):
            return OVERRIDE, None, None
        return (self.file, *self.positions.locate(path))

    def scalar(self, path: NodePath) -> tuple[str | None, Pos | None]:
        """The file and the scalar position of an expression (none for overridden ones)."""
        if self.is_overridden(path):
            return OVERRIDE, None
        return self.file, self.positions.values.get(path)


def _check_with_world(scenario: Scenario, where: _Where) -> list[NormsimError]:
    """What needs the world: its humans model, entity kinds, vocabulary, and the norm file."""
    if scenario.world not in WORLDS:
        file, line, col = where.locate(("world",))
        return [OntologyError(_unknown_world(scenario.world), file=file, line=line, col=col, field="world")]
    schema = WORLDS[scenario.world]
    problems: list[NormsimError] = _check_humans(scenario, schema, where)
    if schema.actions is not None:
        for index, action in enumerate(scenario.actions):
            if action not in schema.actions:
                message = f"world {scenario.world} has no action '{action}' (actions: {', '.join(schema.actions)}){hint(action, schema.actions)}"
                problems.append(_error(("actions", index), message, where))
    for kind in scenario.entities:
        if kind not in schema.entity_kinds:
            message = f"world {scenario.world} has no entity kind '{kind}' (kinds: {', '.join(schema.entity_kinds)}){hint(kind, schema.entity_kinds)}"
            problems.append(_error(("entities", kind), message, where))
    for index in range(len(scenario.reward_features)):
        try:
            scenario._features[index] = _compile_feature(scenario, index, schema.vocabulary, where.scalar)
        except NormsimError as exc:
            problems += exc.flatten()
    problems += _check_norm_file(scenario, where)
    return problems


def _check_humans(scenario: Scenario, schema: WorldSchema, where: _Where) -> list[NormsimError]:
    if schema.humans is None:
        return [] if not scenario.humans else [_error(("humans",), f"world {scenario.world} takes no humans settings", where)]
    try:
        scenario._humans_config = schema.humans.model_validate(scenario.humans)
    except ValidationError as exc:
        return validation_problems(exc, schema.humans, where.locate, prefix=("humans",))
    return []


def _check_norm_file(scenario: Scenario, where: _Where) -> list[NormsimError]:
    if not scenario.norms_path.is_file():
        return [_error(("norms",), f"norm file {scenario.norms_path} does not exist", where)]
    try:
        scenario.load_norms()
    except NormsimError as exc:
        return exc.flatten()
    return []


def _compile_feature(
    scenario: Scenario, index: int, vocabulary: Vocabulary | None, scalar: Callable[[NodePath], tuple[str | None, Pos | None]]
) -> CompiledExpression:
    feature, path = scenario.reward_features[index], ("reward_features", index, "value")
    file, pos = scalar(path)
    return compile_expression(
        feature.value, file=file, field=field_name(path), allowed=vocabulary,
        static=True, kind=feature.for_each, pos=pos, returns=_FEATURE_RESULTS,
    )


def _error(path: NodePath, message: str, where: _Where) -> OntologyError:
    file, line, col = where.locate(path)
    return OntologyError(message, file=file, line=line, col=col, field=field_name(path))


def apply_overrides(data: dict[str, Any], overrides: Mapping[str, Any], file: str) -> list[NodePath]:
    """Set dotted keys (``humans.guest.want_duration``) in ``data``; the paths set, for error positions.

    A string value is read as a YAML scalar or flow collection (``"[1, 2]"`` is a list).
    """
    problems: list[NormsimError] = []
    done: list[NodePath] = []
    for key, raw in overrides.items():
        try:
            path = _override_path(data, key, file)
            value = _override_value(key, raw)
        except NormsimError as exc:
            problems += exc.flatten()
            continue
        container = data
        for part in path[:-1]:
            container = container[part]
        container[path[-1]] = value
        done.append(path)
    if problems:
        raise OntologyError("bad overrides", problems=problems)
    return done


def _override_path(data: Any, key: str, file: str) -> NodePath:
    path: list[str | int] = []
    node = data
    for part in key.split("."):
        if isinstance(node, dict) and part in node:
            path.append(part)
        elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
            path.append(int(part))
        else:
            inside = f" in {field_name(path)}" if path else ""
            choices = [str(k) for k in node] if isinstance(node, dict) else []
            there = f" (there: {', '.join(choices)})" if choices else ""
            message = f"{file} has no setting '{part}'{inside}{there}{hint(part, choices)}"
            raise OntologyError(message, file=OVERRIDE, field=f"--set {key}")
        node = node[path[-1]]
    return tuple(path)


def _override_value(key: str, raw: Any) -> Any:
    if not isinstance(raw, str):
        return copy.deepcopy(raw)
    try:
        parsed = parse_yaml(raw, file=OVERRIDE, empty_ok=True).data
    except NormsimError as exc:
        raise OntologyError(exc.message, file=OVERRIDE, field=f"--set {key}") from None
    return parsed
