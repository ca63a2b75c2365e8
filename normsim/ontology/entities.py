"""Entity kinds of a scenario file: where they stand, their typed statuses, and how scripted humans change them.

One declaration per kind is the single home of its status fields: the norm vocabulary
(``self.FIELD``), the robot's context vector (fields marked ``context``), the activation
network's inputs, the renderer's legend and the demonstrations' context columns all
derive from it. Nothing here runs; ``normsim.worlds`` simulates it.
"""
from __future__ import annotations

import re
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator, model_validator

from normsim.ontology.expressions import hint
from normsim.ontology.norms import FrozenModel, Located

StatusType = Literal["bool", "int", "float"]
PYTHON_TYPES: dict[str, type] = {"bool": bool, "int": int, "float": float}
# Fields every entity has without declaring them (its cell and its place in its kind).
POSITION_FIELDS = ("x", "y")
BUILT_IN_FIELDS = ("x", "y", "index")
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
_COLOR = re.compile(r"^#[0-9a-fA-F]{6}$")

Number = Annotated[float, Field(allow_inf_nan=False)]
Expression = str  # CEL, compiled and type-checked when the scenario loads
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1  # CEL's ints, and numpy's int64 statuses


def int64_problem(value: Any) -> str | None:
    """Why an int literal cannot be a CEL int or an int64 status, or None."""
    if isinstance(value, int) and not isinstance(value, bool) and not INT64_MIN <= value <= INT64_MAX:
        return f"{value} is outside the int64 range (-2**63 .. 2**63 - 1)"
    return None


def _ordered(low: Any, high: Any, what: str) -> None:
    """Literal bounds of a draw: low <= high (expressions are checked when the scenario loads)."""
    numbers = [v for v in (low, high) if isinstance(v, (int, float)) and not isinstance(v, bool)]
    if len(numbers) == 2 and low > high:
        raise ValueError(f"{what}: [low, high] needs low <= high, got [{low}, {high}]")


class UniformInt(FrozenModel):
    """A uniform integer in [low, high], both ends included; bounds may use ``N`` and ``params``."""

    uniform_int: tuple[int | Expression, int | Expression]

    @field_validator("uniform_int", mode="before")
    @classmethod
    def _whole_bounds(cls, value: Any) -> Any:
        """One message for a bound that is no int (not one per member of the union), and int64 bounds."""
        if isinstance(value, (list, tuple)):
            for bound in value:
                if isinstance(bound, bool) or isinstance(bound, float) or not isinstance(bound, (int, str)):
                    raise ValueError(f"uniform_int bounds are ints or CEL int expressions, got {bound!r}")
                if int64_problem(bound):
                    raise ValueError(f"uniform_int: {int64_problem(bound)}")
        return value

    @model_validator(mode="after")
    def _low_high(self) -> UniformInt:
        _ordered(*self.uniform_int, "uniform_int")
        return self


class Uniform(FrozenModel):
    """A uniform double in [low, high)."""

    uniform: tuple[Number | Expression, Number | Expression]

    @model_validator(mode="after")
    def _low_high(self) -> Uniform:
        _ordered(*self.uniform, "uniform")
        return self


class Bernoulli(FrozenModel):
    """True with probability p."""

    bernoulli: Number | Expression

    @field_validator("bernoulli")
    @classmethod
    def _probability(cls, value: Any) -> Any:
        return _probability(value)


Draw = UniformInt | Uniform | Bernoulli
_DRAWS = {"uniform_int": UniformInt, "uniform": Uniform, "bernoulli": Bernoulli}


def _probability(value: Any) -> Any:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and not 0.0 <= value <= 1.0:
        raise ValueError(f"a probability must lie in [0, 1], got {value}")
    return value


class StatusField(FrozenModel):
    """A typed status field of every entity of a kind.

    ``initial`` is a constant, a seeded draw, or a CEL expression (on ``self``'s cell and
    the fields declared before it, ``params``, ``N`` and the kinds declared before this
    one). ``context: true`` puts the field in the robot's observation (a bool as 0/1, a
    number scaled from ``range`` to [0, 1]).
    """

    type: StatusType
    initial: bool | int | Number | Expression | Draw | None = None
    context: bool = False
    range: tuple[Number, Number] | None = None
    description: str = ""

    @field_validator("initial", mode="before")
    @classmethod
    def _one_draw(cls, value: Any) -> Any:
        """A mapping naming a draw is that draw: its own message, not one per member of the union."""
        if isinstance(value, dict) and len(value) == 1 and next(iter(value)) in _DRAWS:
            return _DRAWS[next(iter(value))].model_validate(value)  # a ValidationError here names the draw's field
        if int64_problem(value):
            raise ValueError(int64_problem(value))
        return value

    @model_validator(mode="after")
    def _consistent(self) -> StatusField:
        problems = []
        if self.context and self.type != "bool" and self.range is None:
            problems.append((("range",), f"a {self.type} context field needs `range: [low, high]` (it is scaled to [0, 1])"))
        if self.range is not None and not self.range[0] < self.range[1]:
            problems.append((("range",), "range must be [low, high] with low < high"))
        value = self.initial
        if isinstance(value, bool) and self.type != "bool" or isinstance(value, (int, float)) and not isinstance(value, bool) and self.type == "bool":
            problems.append((("initial",), f"initial value {value!r} is not a {self.type}"))
        if isinstance(value, float) and self.type == "int" and not value.is_integer():
            problems.append((("initial",), f"initial value {value!r} is not an int"))
        if isinstance(value, Bernoulli) and self.type != "bool" or isinstance(value, (UniformInt, Uniform)) and self.type == "bool":
            problems.append((("initial",), f"a {type(value).__name__.lower()} draw cannot give a {self.type}"))
        if isinstance(value, Uniform) and self.type == "int":
            problems.append((("initial",), "uniform gives a float: use uniform_int for an int field"))
        if problems:
            raise Located(problems)
        return self

    @property
    def default(self) -> bool | int | float:
        return PYTHON_TYPES[self.type]()


class Rule(FrozenModel):
    """An update of an entity's statuses, each step: where ``when`` holds, with ``probability``, ``set`` the fields.

    Rules run in order and each sees what the rules before it set; within one rule every
    expression sees the statuses as they were before it.
    """

    when: Expression = "true"
    probability: Number | Expression = 1.0
    set: dict[str, Expression | bool | int | Number] = Field(min_length=1)

    @field_validator("probability")
    @classmethod
    def _probability(cls, value: Any) -> Any:
        return _probability(value)


class PolicyRule(FrozenModel):
    """One line of a scripted policy: the first whose ``when`` holds (with ``probability``) picks the action.

    ``action`` is one action name, or a list of them to choose from uniformly.
    """

    when: Expression = "true"
    probability: Number | Expression = 1.0
    action: str | tuple[str, ...]

    @field_validator("probability")
    @classmethod
    def _probability(cls, value: Any) -> Any:
        return _probability(value)

    @property
    def choices(self) -> tuple[str, ...]:
        return (self.action,) if isinstance(self.action, str) else self.action


class DisplayRule(FrozenModel):
    """How pictures show an entity: the first rule whose ``when`` holds names its status and colour."""

    when: Expression = "true"
    status: str
    color: str | None = None

    @field_validator("color")
    @classmethod
    def _hex(cls, value: str | None) -> str | None:
        if value is not None and not _COLOR.match(value):
            raise ValueError(f"color must be '#rrggbb', got {value!r}")
        return value


class EntityKind(FrozenModel):
    """A kind of entity (guests, supply locations, patients): its cells, statuses and, for humans, behaviour.

    ``count`` is how many there are: ``N`` (the scenario's ``objects``), a number, or a CEL
    int expression of ``N`` and ``params``. A literal ``count: 1`` makes the kind a single
    entity, named by its kind in expressions (``runner.y``); otherwise expressions see the
    kind as a list (``guest.exists(g, g.wants)``). The first ``count`` of ``cells`` are
    taken; beyond them ``beyond_listed`` places the rest: ``free`` (a fixed shuffle of the
    free cells) or ``spread`` (evenly along y from the first listed cell to the last,
    alternating between the listed cells' smallest and largest x).
    """

    description: str = ""
    count: int | Expression = "N"
    cells: tuple[tuple[int, int], ...] = ()
    beyond_listed: Literal["free", "spread"] | None = None
    agent: bool = False
    status: dict[str, StatusField] = Field(default_factory=dict)
    actions: tuple[str, ...] = ()
    policy: tuple[PolicyRule, ...] = ()
    behaviour: str | None = None
    behaviour_settings: dict[str, str | bool | int | Number] = Field(default_factory=dict)
    rules: tuple[Rule, ...] = ()
    display: tuple[DisplayRule, ...] = ()
    activation_inputs: dict[str, Expression] = Field(default_factory=dict)

    @field_validator("count", mode="before")
    @classmethod
    def _positive(cls, value: Any) -> Any:
        if isinstance(value, bool):
            raise ValueError(f"count must be an int >= 1 or a CEL int expression, got {value!r}")
        if isinstance(value, int) and value < 1:
            raise ValueError(f"count must be >= 1 (a kind has at least one entity), got {value}")
        if int64_problem(value):
            raise ValueError(int64_problem(value))
        return value

    @model_validator(mode="after")
    def _consistent(self) -> EntityKind:
        problems: list[tuple[tuple[str | int, ...], str]] = []
        for name in self.status:
            if not _NAME.match(name):
                problems.append((("status", name), f"field name {name!r} must be snake_case"))
            elif name in ("index", "distance"):
                problems.append((("status", name), f"'{name}' is built in: every entity has it"))
        if self.agent:
            if not self.actions:
                problems.append((("actions",), "an agent kind needs its named `actions`"))
            if not self.policy and self.behaviour is None:
                problems.append((("policy",), "an agent kind needs a scripted `policy` (or a `behaviour`)"))
        elif self.actions or self.policy:
            where = "actions" if self.actions else "policy"
            problems.append(((where,), "only an `agent: true` kind has actions and a policy"))
        seen: set[str] = set()
        for index, action in enumerate(self.actions):
            if not _NAME.match(action):
                problems.append((("actions", index), f"action name {action!r} must be snake_case"))
            if action in seen:
                problems.append((("actions", index), f"duplicate action '{action}'"))
            seen.add(action)
        for index, line in enumerate(self.policy):
            for action in line.choices:
                if action not in self.actions:
                    known = ", ".join(self.actions) or "none"
                    problems.append((("policy", index, "action"), f"unknown action '{action}' (actions: {known}){hint(action, self.actions)}"))
        last = self.policy[-1] if self.policy else None
        if last is not None and (last.when.strip() != "true" or last.probability != 1.0):
            problems.append((("policy", len(self.policy) - 1, "when"), "the last policy line must always hold (no `when`, no `probability`) so that every step has an action"))
        for index, rule in enumerate(self.rules):
            for name in rule.set:
                if name not in self.status:
                    declared = ", ".join(self.status) or "none"
                    problems.append((("rules", index, "set", name), f"sets undeclared status field '{name}' (declared: {declared})"))
        if problems:
            raise Located(problems)
        return self

    @property
    def single(self) -> bool:
        """Exactly one entity, named by its kind in expressions (a literal ``count: 1``)."""
        return self.count == 1 and not isinstance(self.count, bool)

    @property
    def context_fields(self) -> tuple[str, ...]:
        return tuple(name for name, spec in self.status.items() if spec.context)

    @property
    def moves(self) -> bool:
        """Its position is status (``x``/``y`` declared): it is not bound to its cell."""
        return any(name in self.status for name in POSITION_FIELDS)

    def field_types(self) -> dict[str, type]:
        """Every field an expression sees on ``self`` (or an element of the kind's list)."""
        types: dict[str, type] = {"x": int, "y": int, "index": int}
        types.update({name: PYTHON_TYPES[spec.type] for name, spec in self.status.items()})
        return types


class Metric(FrozenModel):
    """A headline rate from norm events.

    ``per: period``: ``count`` events over the norm's activation periods; ``per: entity``:
    (episode, entity) pairs with at least one ``count`` event over those whose instance was
    ever active.
    """

    norm: str
    count: Literal["fulfilled", "violated"]
    per: Literal["period", "entity"]
    better: Literal["higher", "lower"]
    description: str
