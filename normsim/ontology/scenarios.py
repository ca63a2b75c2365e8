"""Scenario files: the model, name lookup, ``--set`` overrides, and the checks of the whole declaration."""
from __future__ import annotations

import copy
import math
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

from pydantic import Field, PrivateAttr, ValidationError, field_validator, model_validator

from normsim.core import plugins
from normsim.errors import NormsimError, OntologyError
from normsim.files import FileRefused, check_regular
from normsim.ontology import vector
from normsim.ontology.entities import POSITION_FIELDS, Bernoulli, EntityKind, Metric, Uniform, UniformInt, int64_problem
from normsim.ontology.expressions import CompiledExpression, FieldTypes, Vocabulary, compile_expression, hint
from normsim.ontology.norms import FrozenModel, Located, NormSet, field_name, load_norms, validation_problems
from normsim.ontology.yamlio import NodePath, Pos, PositionMap, YamlDoc, dump_yaml, load_yaml, parse_yaml

# normsim/ontology/scenarios.py -> the repository root (the same as Path(normsim.__file__).parents[1]).
REPO_ROOT = Path(__file__).resolve().parents[2]
SHIPPED_DATA = "_data"  # normsim/_data/{scenarios,norms} in a wheel (setup.py copies the repository's folders)
OVERRIDE = "<override>"
_FEATURE_RESULTS = (bool, int, float)
_RESERVED = ("robot", "self", "t", "N", "params", "action", "grid")
MAX_COUNT = 1_000_000  # entities of a kind (as many as the CLI's cells x objects allow)
MAX_HORIZON = 100_000  # steps of an episode: a command's episodes x horizon is bounded too (normsim.cliargs)
MAX_EXPRESSION_COST = 10_000_000  # values one evaluation of a dynamic expression may compute (vector.VectorExpression.cost)
_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
# Words an expression cannot use as a name: CEL's keywords and reserved words, and the functions and macros it calls.
_CEL_WORDS = frozenset(vector._KEYWORDS | vector._RESERVED | {
    "int", "uint", "double", "bool", "string", "bytes", "list", "map", "type", "dyn", "null_type", "size", "has",
    "exists", "all", "exists_one", "filter", "matches", "contains", "startsWith", "endsWith", "timestamp", "duration"})

# The robot's moves by action name: (dx, dy). A lane is an x column, forward is +y.
ROBOT_MOVES: dict[str, tuple[int, int]] = {
    "right": (1, 0),
    "left": (-1, 0),
    "up": (0, 1),
    "down": (0, -1),
    "stay": (0, 0),
    "lane_up": (1, 0),
    "lane_down": (-1, 0),
    "forward": (0, 1),
}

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
    """A situation, its norm file and every setting of one experiment."""

    name: str
    description: str = ""
    engine: str | None = None  # a Python world (entry-point group normsim.worlds); None: the generic engine
    norms: str
    objects: int = Field(ge=1)
    grid: Grid
    actions: tuple[str, ...] = Field(min_length=1)
    robot: RobotSpec
    domain: Domain
    gamma: float = Field(gt=0, lt=1)
    beta: float = Field(gt=0, allow_inf_nan=False)
    expert_beta: float = Field(gt=0, allow_inf_nan=False)
    horizon: int = Field(ge=1, le=MAX_HORIZON)
    params: dict[str, Annotated[bool | int | float, Field(allow_inf_nan=False)]] = Field(default_factory=dict)
    entities: dict[str, EntityKind] = Field(min_length=1)
    metrics: dict[str, Metric] = Field(default_factory=dict)
    reward_features: tuple[RewardFeature, ...] = Field(min_length=1)
    demonstrations: DemonstrationCounts
    _source: Path | None = PrivateAttr(default=None)
    _file: str | None = PrivateAttr(default=None)
    _norm_set: NormSet | None = PrivateAttr(default=None)
    _compiled: dict[NodePath, CompiledExpression] = PrivateAttr(default_factory=dict)
    _overrides: dict[str, Any] = PrivateAttr(default_factory=dict)
    _where: _Where | None = PrivateAttr(default=None)

    @field_validator("params", mode="before")
    @classmethod
    def _plain_values(cls, value: Any) -> Any:
        """One message for a parameter that is no number or bool (not one per member of the union)."""
        if isinstance(value, dict):
            problems = [((name,), f"must be a number or a bool, got {item!r}") for name, item in value.items()
                        if not isinstance(item, (bool, int, float))]
            problems += [((name,), int64_problem(item)) for name, item in value.items() if int64_problem(item)]
            if problems:
                raise Located(problems)
        return value

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        problems = self._outside_cells() + _duplicates(self.actions, ("actions",), "action")
        for index, action in enumerate(self.actions):
            if action not in ROBOT_MOVES:
                problems.append((("actions", index), f"unknown robot action '{action}' (actions: {', '.join(ROBOT_MOVES)}){hint(action, ROBOT_MOVES)}"))
        problems += _duplicates([f.name for f in self.reward_features], ("reward_features",), "feature name", "name")
        for kind in self.entities:
            if not _IDENTIFIER.match(kind) or kind in _CEL_WORDS:
                why = "is a word of CEL" if kind in _CEL_WORDS else "is no CEL identifier (letters, digits, _)"
                problems.append((("entities", kind), f"kind name '{kind}' {why}: expressions could not name it"))
            elif kind in _RESERVED:
                problems.append((("entities", kind), f"'{kind}' is a built-in name of expressions: name the kind otherwise"))
            elif kind in self.params:
                problems.append((("entities", kind), f"'{kind}' is also a parameter: name one of them otherwise"))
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
        problems += self._agent_collisions()
        if problems:
            raise Located(problems)
        return self

    def _agent_collisions(self) -> list[tuple[NodePath, str]]:
        """A single agent named like an agent of a counted kind (``guest_0`` beside ``guest``): one would hide the other."""
        counted = [kind for kind, spec in self.entities.items() if spec.agent and not spec.single]
        problems = []
        for kind, spec in self.entities.items():
            for other in counted:
                if spec.agent and kind != other and re.fullmatch(rf"{re.escape(other)}_\d+", kind):
                    problems.append((("entities", kind), f"agent kind '{kind}' is also the name of an agent of kind "
                                                         f"'{other}' ({other}_0, {other}_1, ...): name it otherwise"))
        return problems

    def _outside_cells(self) -> list[tuple[NodePath, str]]:
        cells: list[tuple[NodePath, Cell]] = [(("robot", "start"), self.robot.start)]
        cells += [(("domain", "goal", i), cell) for i, cell in enumerate(self.domain.goal)]
        cells += [(("entities", kind, "cells", i), cell) for kind, spec in self.entities.items() for i, cell in enumerate(spec.cells)]
        width, height = self.grid.width, self.grid.height
        outside = [
            (path, f"cell ({x}, {y}) is outside the {width} x {height} grid (0 <= x < {width}, 0 <= y < {height})")
            for path, (x, y) in cells
            if not (0 <= x < width and 0 <= y < height)
        ]
        for kind, spec in self.entities.items():  # a moving entity's literal start, and the literal cells rules move it to
            places = [(("status", axis, "initial"), axis, spec.status[axis].initial) for axis in POSITION_FIELDS if axis in spec.status]
            places += [(("rules", i, "set", axis), axis, rule.set[axis]) for i, rule in enumerate(spec.rules)
                       for axis in POSITION_FIELDS if axis in rule.set]
            for at, axis, value in places:
                size = width if axis == "x" else height
                if isinstance(value, int) and not isinstance(value, bool) and not 0 <= value < size:
                    outside.append((("entities", kind) + at,
                                    f"{axis} = {value} is outside the {width} x {height} grid (0 <= {axis} < {size})"))
        return outside

    @property
    def vocabulary(self) -> Vocabulary:
        """The names this scenario's expressions may use, from its entity declarations."""
        single = {kind: spec.field_types() for kind, spec in self.entities.items() if spec.single}
        params: FieldTypes = {name: type(value) for name, value in self.params.items()}
        return Vocabulary(
            entity_fields={kind: spec.field_types() for kind, spec in self.entities.items()},
            globals={"params": params, **single},
            lists=tuple(kind for kind, spec in self.entities.items() if not spec.single),
        )

    @property
    def expressions(self) -> dict[NodePath, CompiledExpression]:
        """Every compiled expression of the file, by its place in it."""
        return dict(self._compiled)

    def expression(self, *path: str | int) -> CompiledExpression:
        """A compiled expression of the declaration, by its place in the file (``"entities", "guest", "rules", 0, "when"``)."""
        return self._compiled[tuple(path)]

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
    def judged_by_own_norms(self) -> bool:
        """Whether the norm file in use is the one the file names (its metrics are defined on that one)."""
        return "norms" not in self._overrides

    def with_own_norms(self) -> Scenario:
        """The same scenario with the norm file it names (``--set norms=...`` undone): the judge of its metrics."""
        if self.judged_by_own_norms:
            return self
        return load_scenario(self.source_path, {k: v for k, v in self._overrides.items() if k != "norms"})

    @property
    def norms_path(self) -> Path:
        """The norm file, resolved against the scenario file's folder."""
        base = self._source.parent if self._source is not None else Path.cwd()
        return Path(os.path.abspath(base / self.norms))  # not resolve(): a symlink loop must reach the file checks

    def _norms_file(self) -> str:
        """The norm file as errors name it: beside the scenario's name as the user gave it."""
        if self._file is None:
            return str(self.norms_path)
        return os.path.normpath(os.path.join(os.path.dirname(self._file), self.norms))

    def load_norms(self) -> NormSet:
        """The scenario's norms, checked against its declared vocabulary and entity kinds."""
        if self._norm_set is None:
            self._norm_set = load_norms(self._norms_file(), self.vocabulary, tuple(self.entities))
        return self._norm_set

    def compiled_feature(self, feature: int | str) -> CompiledExpression:
        """The compiled ``value`` of a reward feature given by position or name."""
        names = [f.name for f in self.reward_features]
        index = names.index(feature) if isinstance(feature, str) else feature
        return self.expression("reward_features", index, "value")

    def resolved_yaml(self) -> str:
        """The effective scenario (overrides applied) as YAML, for provenance."""
        return dump_yaml(self.model_dump(mode="json"))

    def task_yaml(self) -> str:
        """``resolved_yaml`` with every display colour null: what provenance compares, since a colour changes no
        episode (and so files from before the shipped scenarios declared colours still match)."""
        return dump_yaml(_colourless(self.model_dump(mode="json")))


def task_text(resolved: str) -> str:
    """A stored ``resolved_yaml`` text in ``task_yaml``'s form (its display colours null); a text that does not
    parse is returned as it is (so it matches no scenario)."""
    try:
        return dump_yaml(_colourless(parse_yaml(resolved, file="stored scenario").data))
    except OntologyError:
        return resolved


def _colourless(data: Any) -> Any:
    """``data`` with its display colours null, in place; a stored text of another shape is left as it is."""
    entities = data.get("entities") if isinstance(data, dict) else None
    for kind in entities.values() if isinstance(entities, dict) else ():
        rules = kind.get("display") if isinstance(kind, dict) else None
        for rule in rules if isinstance(rules, list) else ():
            if isinstance(rule, dict) and "color" in rule:
                rule["color"] = None
    return data


def _duplicates(values: list[str] | tuple[str, ...], path: NodePath, what: str, member: str | None = None) -> list[tuple[NodePath, str]]:
    seen: set[str] = set()
    problems = []
    for index, value in enumerate(values):
        if value in seen:
            problems.append((path + (index,) + ((member,) if member else ()), f"duplicate {what} '{value}'"))
        seen.add(value)
    return problems


def shipped_root() -> Path:
    """The folder holding the shipped ``scenarios/`` and ``norms/``: the installed package's data
    (``importlib.resources``), or the repository itself in a source checkout or editable install."""
    from importlib.resources import files

    data = Path(str(files("normsim") / SHIPPED_DATA))
    return data if (data / "scenarios").is_dir() else REPO_ROOT


def scenario_roots() -> tuple[Path, ...]:
    """Where a bare scenario name is looked up, in order: the working folder, then the shipped scenarios."""
    return tuple(dict.fromkeys(root.resolve() for root in (Path.cwd(), shipped_root())))  # once each


def known_scenarios() -> list[str]:
    """The names a bare scenario name can take here (the working folder's and the shipped ones)."""
    return sorted({p.stem for root in scenario_roots() for p in (root / "scenarios").glob("*.yaml")})


def find_scenario(name_or_path: str | os.PathLike[str]) -> Path:
    """An existing path as is; a bare name as ``scenarios/<name>.yaml`` here, then among the shipped ones."""
    given = Path(name_or_path)
    if given.is_file():
        return given
    if given.suffix or len(given.parts) != 1:
        raise OntologyError("no such scenario file", file=str(given))
    roots = scenario_roots()
    for root in roots:
        candidate = root / "scenarios" / f"{given}.yaml"
        if candidate.is_file():
            return candidate
    known = known_scenarios()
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
        raise OntologyError("a scenario file is a mapping of keys (`name:`, `grid:`, `entities:`, ...)", file=doc.file, line=line, col=col)
    data = copy.deepcopy(doc.data)
    where = _Where(doc.file, doc.positions, apply_overrides(data, overrides or {}, doc.file))
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        raise OntologyError("invalid scenario", problems=validation_problems(exc, Scenario, where.locate)) from None
    scenario._source, scenario._file = Path(doc.file).resolve(), doc.file
    scenario._overrides = dict(overrides or {})
    scenario._where = where
    problems = _check_declaration(scenario, where)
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


def _check_declaration(scenario: Scenario, where: _Where) -> list[NormsimError]:
    """Compile and type-check every expression of the declaration, then the norm file against it."""
    problems: list[NormsimError] = []
    for path, source, options in _expressions(scenario):
        file, pos = where.scalar(path)
        if pos is None and file != OVERRIDE:  # a literal (true, 3) written as a YAML scalar
            line, col = where.positions.locate(path)
            pos = Pos(line, col, ((0, line, col),)) if line is not None else None
        try:
            scenario._compiled[path] = compile_expression(
                source, file=file, field=field_name(path), allowed=scenario.vocabulary, pos=pos, **options
            )
        except NormsimError as exc:
            problems += exc.flatten()
    problems += _check_behaviours(scenario, where)
    if not problems:
        problems += _check_static_values(scenario, where)
    problems += _check_norm_file(scenario, where)
    if not problems and scenario.judged_by_own_norms:  # metrics are defined on the file's own norms
        problems += _check_metrics(scenario, where)
    return problems


def _expressions(scenario: Scenario):
    """Every expression of the declaration: (path, CEL source, compile options)."""
    types = {"bool": (bool,), "int": (int,), "float": (float,)}
    for index, feature in enumerate(scenario.reward_features):
        yield ("reward_features", index, "value"), feature.value, dict(static=True, kind=feature.for_each, returns=_FEATURE_RESULTS)
    for kind, spec in scenario.entities.items():
        at = ("entities", kind)
        if isinstance(spec.count, str):
            yield at + ("count",), spec.count, dict(static=True, returns=(int,))
        for name, field in spec.status.items():
            initial = field.initial
            if isinstance(initial, str):
                yield at + ("status", name, "initial"), initial, dict(kind=kind, returns=types[field.type])
            for key, bound in _draw_bounds(initial):
                if isinstance(bound, str):
                    returns = (float,) if key[0] == "bernoulli" or field.type == "float" else (int,)
                    yield at + ("status", name, "initial") + key, bound, dict(static=True, returns=returns)
        extra = {"action": str} if spec.agent else None
        for index, rule in enumerate(spec.rules):
            yield at + ("rules", index, "when"), rule.when, dict(kind=kind, returns=(bool,), extra=extra)
            if isinstance(rule.probability, str):
                yield at + ("rules", index, "probability"), rule.probability, dict(kind=kind, returns=(float,), extra=extra)
            for name, value in rule.set.items():
                source = _literal(value)
                yield at + ("rules", index, "set", name), source, dict(kind=kind, returns=types[spec.status[name].type], extra=extra)
        for index, line in enumerate(spec.policy):
            yield at + ("policy", index, "when"), line.when, dict(kind=kind, returns=(bool,))
            if isinstance(line.probability, str):
                yield at + ("policy", index, "probability"), line.probability, dict(kind=kind, returns=(float,))
        for index, show in enumerate(spec.display):
            yield at + ("display", index, "when"), show.when, dict(kind=kind, returns=(bool,))
        for name, source in spec.activation_inputs.items():
            yield at + ("activation_inputs", name), source, dict(static=True, kind=kind, returns=_FEATURE_RESULTS)


def _draw_bounds(initial: Any):
    if isinstance(initial, UniformInt):
        yield from ((("uniform_int", i), bound) for i, bound in enumerate(initial.uniform_int))
    elif isinstance(initial, Uniform):
        yield from ((("uniform", i), bound) for i, bound in enumerate(initial.uniform))
    elif isinstance(initial, Bernoulli):
        yield ("bernoulli",), initial.bernoulli


def _literal(value: Any) -> str:
    """A YAML value of a ``set:`` as CEL source (``true``, ``3``, ``2.0``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)  # a float's repr always reads as a CEL double


def available_behaviours() -> dict[str, Any]:
    """Installed Python behaviours of human kinds (entry points in group ``normsim.behaviours``), by name."""
    return plugins.installed(plugins.BEHAVIOURS)


def _check_behaviours(scenario: Scenario, where: _Where) -> list[NormsimError]:
    known = None
    problems = []
    for kind, spec in scenario.entities.items():
        if spec.behaviour is None:
            continue
        known = available_behaviours() if known is None else known
        if spec.behaviour not in known:
            names = ", ".join(sorted(known)) or "none installed"
            message = f"unknown behaviour '{spec.behaviour}' (installed: {names}){hint(spec.behaviour, known)}"
            problems.append(_error(("entities", kind, "behaviour"), message, where))
    return problems


def _static_names(scenario: Scenario) -> dict[str, Any]:
    """What counts and draw bounds see: ``params``, ``N`` and ``grid`` (as the engine gives them)."""
    return {"params": dict(scenario.params), "N": scenario.objects,
            "grid": {"width": scenario.grid.width, "height": scenario.grid.height}}


def _static_value(scenario: Scenario, path: NodePath, value: Any) -> Any:
    """A count or a draw's bound: the literal, or the expression's value (an overflow is its error)."""
    if not isinstance(value, str):
        return value
    expression = scenario.expression(*path)
    try:
        return expression(_static_names(scenario))
    except KeyError as missing:
        raise expression.error(f"may only use params, N and grid here, not {missing}") from None


def entity_counts(scenario: Scenario) -> dict[str, int]:
    """Each kind's number of entities (literal or evaluated)."""
    return {kind: int(_static_value(scenario, ("entities", kind, "count"), spec.count)) for kind, spec in scenario.entities.items()}


def _check_static_values(scenario: Scenario, where: _Where) -> list[NormsimError]:
    """Counts >= 1 and draws whose bounds are ordered and in range, evaluated now with N and params known."""
    problems: list[NormsimError] = []
    for kind, spec in scenario.entities.items():
        at = ("entities", kind)
        try:
            count = _static_value(scenario, at + ("count",), spec.count)
            if count < 1:
                problems.append(_error(at + ("count",), f"gives {count} entities with N = {scenario.objects}: "
                                                        f"a kind has at least 1", where))
            for name, status in spec.status.items():
                problems += _check_draw(scenario, at + ("status", name, "initial"), status.initial, where)
        except NormsimError as error:
            problems += error.flatten()
    return problems


def _check_draw(scenario: Scenario, at: NodePath, draw: Any, where: _Where) -> list[NormsimError]:
    values = {key: _static_value(scenario, at + key, bound) for key, bound in _draw_bounds(draw)}
    if isinstance(draw, Bernoulli):
        p = values[("bernoulli",)]
        if not 0.0 <= p <= 1.0:
            return [_error(at + ("bernoulli",), f"gives {p}: a probability must lie in [0, 1]", where)]
    elif values:
        name = "uniform_int" if isinstance(draw, UniformInt) else "uniform"
        low, high = values[(name, 0)], values[(name, 1)]
        if not low <= high:  # (NaN too)
            return [_error(at + (name,), f"gives [{low}, {high}] with N = {scenario.objects}: a draw needs low <= high", where)]
        if not (math.isfinite(low) and math.isfinite(high)):
            return [_error(at + (name,), f"gives [{low}, {high}]: a draw needs finite bounds", where)]
    return []


def check_world_limits(scenario: Scenario) -> None:
    """What a world of this scenario may not exceed, checked before it is built (the engine calls this):
    each kind's count, and the cost of every dynamic expression with N and the counts known."""
    counts = entity_counts(scenario)
    for kind, count in counts.items():
        if count > MAX_COUNT:
            raise scenario.error(("objects",) if scenario.entities[kind].count == "N" else ("entities", kind, "count"),
                                 f"{count:,} {kind} entities, more than the {MAX_COUNT:,} of a kind")
    problems = _check_costs(scenario, counts)
    if problems:
        raise OntologyError("expressions too costly", problems=problems)


def _check_costs(scenario: Scenario, counts: dict[str, int]) -> list[NormsimError]:
    """Every dynamic expression (the scenario's and its norms') within MAX_EXPRESSION_COST."""
    compiled = [(scenario.expression(*path), options.get("kind")) for path, _, options in _expressions(scenario)
                if not options.get("static")]
    norm_set = scenario.load_norms()
    for index, norm in enumerate(norm_set.norms):
        for field in ("activation", "deactivation", "deadline"):
            if norm.expression(field) is not None:
                compiled.append((norm_set.compiled(index, field), norm.for_each))
    problems = []
    for expression, kind in compiled:
        rows = counts.get(kind, 1) if kind is not None else 1
        cost = expression.vector.cost(counts, rows) if expression.vector is not None else 0
        if cost > MAX_EXPRESSION_COST:
            sizes = ", ".join(f"{k}: {n}" for k, n in counts.items())
            problems.append(expression.error(f"would compute ~{cost:,} values per evaluation with N = {scenario.objects} "
                                             f"({sizes}), over the cost limit of {MAX_EXPRESSION_COST:,}: nest fewer "
                                             f"macros or use fewer objects"))
    return problems


def _check_metrics(scenario: Scenario, where: _Where) -> list[NormsimError]:
    norms = {norm.id: norm for norm in scenario.load_norms().norms}
    problems = []
    for name, metric in scenario.metrics.items():
        norm = norms.get(metric.norm)
        if norm is None:
            message = f"no norm '{metric.norm}' in {scenario.norms} (norms: {', '.join(norms)}){hint(metric.norm, norms)}"
            problems.append(_error(("metrics", name, "norm"), message, where))
        elif norm.modality == "permission":
            problems.append(_error(("metrics", name, "norm"), f"'{norm.id}' is a permission: it is never fulfilled or violated", where))
        elif metric.per == "entity" and norm.for_each is None:
            problems.append(_error(("metrics", name, "per"), f"'{norm.id}' has no for_each: count it per period", where))
    return problems


def _check_norm_file(scenario: Scenario, where: _Where) -> list[NormsimError]:
    path = scenario.norms_path
    try:
        path.resolve(strict=True)
    except RuntimeError:  # pathlib's word for a symlink loop
        return [_error(("norms",), f"norm file {path} is a symlink loop, not a file", where)]
    except OSError:
        pass
    if not path.is_file():
        try:
            check_regular(path)
        except FileRefused as refused:
            if str(refused) != "no such file":  # a folder, a FIFO, a device: not "missing"
                return [_error(("norms",), f"norm file {path}: {refused}", where)]
        where_from = f" (looked for next to the scenario file, {scenario.norms!r})" if not os.path.isabs(scenario.norms) else ""
        return [_error(("norms",), f"norm file {path} does not exist{where_from}", where)]
    try:
        scenario.load_norms()
    except NormsimError as exc:
        return exc.flatten()
    return []


def _error(path: NodePath, message: str, where: _Where) -> OntologyError:
    file, line, col = where.locate(path)
    return OntologyError(message, file=file, line=line, col=col, field=field_name(path))


def apply_overrides(data: dict[str, Any], overrides: Mapping[str, Any], file: str) -> list[NodePath]:
    """Set dotted keys (``params.want_duration``, ``entities.guest.count``) in ``data``; the paths set, for error positions.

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
        try:
            value = _as_param(path, container[path[-1]], value, key)
        except NormsimError as exc:
            problems += exc.flatten()
            continue
        container[path[-1]] = value
        done.append(path)
    if problems:
        raise OntologyError("bad overrides", problems=problems)
    return done


def _as_param(path: NodePath, old: Any, new: Any, key: str) -> Any:
    """A parameter keeps the type the file gives it (expressions are typed by it): an int set to a
    whole float (``1e3``) is that int, to any other float an error here rather than in some expression."""
    int_param = len(path) == 2 and path[0] == "params" and isinstance(old, int) and not isinstance(old, bool)
    if not int_param or not isinstance(new, float):
        return new
    if new.is_integer():
        return int(new)
    raise OntologyError(f"the file gives an int here; {new!r} is not one", file=OVERRIDE, field=f"--set {key}")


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
    if isinstance(parsed, str) and _FLOAT.fullmatch(parsed.strip()):  # YAML 1.1 reads 1e308 as text; a number is meant
        return float(parsed)
    return parsed


_FLOAT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")
