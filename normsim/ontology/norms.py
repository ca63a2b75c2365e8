"""Norm files: the models, their loading, and the mapping of validation errors to file positions."""
from __future__ import annotations

import os
import re
import types
from collections.abc import Callable, Collection, Iterable
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, field_validator, model_validator

from normsim.core.problem import SHORT_MODALITY, modality_sign
from normsim.errors import NormsimError, OntologyError
from normsim.ontology.expressions import CompiledExpression, Vocabulary, compile_expression, hint
from normsim.ontology.yamlio import NodePath, PositionMap, YamlDoc, load_yaml

Modality = Literal["obligation", "prohibition", "permission"]
MODALITIES: tuple[str, ...] = get_args(Modality)
_SNAKE = re.compile(r"^[a-z][a-z0-9_]*$")


# Expression fields of a norm: (static, result types). Static ones are evaluated once per robot cell.
NORM_EXPRESSIONS: dict[str, tuple[bool, tuple[type, ...]]] = {
    "applies": (True, (bool,)),
    "target": (True, (bool, int, float)),
    "activation": (False, (bool,)),
    "deactivation": (False, (bool,)),
    "deadline": (False, (int,)),  # optional: steps from activation, evaluated when an instance activates
}
# Optional expression fields: absent from a norm, they are not compiled.
OPTIONAL_EXPRESSIONS = ("deadline",)
ConflictRule = Literal["priority", "prohibition_wins", "obligation_wins"]
DEFAULT_CONFLICTS: str = "priority"

# Where a node path was written: (file, line, col).
Locate = Callable[[NodePath], tuple[str | None, int | None, int | None]]


class FrozenModel(BaseModel):
    """Immutable, strict about unknown fields; equal when the data are (source positions aside)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    def __eq__(self, other: object) -> bool:
        return type(self) is type(other) and self.model_dump() == other.model_dump()

    def __hash__(self) -> int:
        return hash(self.model_dump_json())


class Located(ValueError):
    """Problems a model validator found, each at a node path relative to the model."""

    def __init__(self, problems: list[tuple[NodePath, str]]) -> None:
        super().__init__("; ".join(f"{field_name(path)}: {message}" for path, message in problems))
        self.problems = problems


def field_name(path: Iterable[str | int]) -> str:
    """``("norms", 0, "id")`` -> ``norms[0].id``."""
    name = ""
    for part in path:
        name += f"[{part}]" if isinstance(part, int) else (f".{part}" if name else str(part))
    return name


class Norm(FrozenModel):
    """One norm; ``for_each`` binds it to every entity of a kind (one instance, one reward function each).

    Without ``for_each`` a norm is one global instance and its expressions have no ``self``.
    """

    id: str
    description: str
    modality: Modality
    for_each: str | None = None
    applies: str = "true"
    target: str
    activation: str
    deactivation: str
    sanction: float = Field(ge=0, allow_inf_nan=False)
    authority: str
    priority: int = Field(ge=1)
    deadline: Annotated[int, Field(ge=1)] | str | None = None  # obligations: steps from activation (int or CEL int)
    lifts: tuple[str, ...] = ()  # permissions: the prohibitions that do not bite where this permission holds
    repair: str | None = None  # obligations, prohibitions: the norm whose instance a violation activates

    def expression(self, field: str) -> str | None:
        """The CEL text of an expression field (an int deadline as its literal); None when absent."""
        value = getattr(self, field)
        return None if value is None else str(value)

    @field_validator("id")
    @classmethod
    def _snake_case(cls, value: str) -> str:
        if not _SNAKE.match(value):
            raise ValueError(f"id {value!r} must be snake_case: a lower-case letter, then a-z, 0-9 or _")
        return value

    @field_validator("modality", mode="before")
    @classmethod
    def _long_modality(cls, value: Any) -> Any:
        value = SHORT_MODALITY.get(value, value) if isinstance(value, str) else value
        if value not in MODALITIES:
            raise ValueError(f"unknown modality {value!r} (expected obligation, prohibition, permission, or O, F, P)")
        return value

    @property
    def sign(self) -> int:
        """+1 for an obligation, -1 for a prohibition, 0 for a permission."""
        return modality_sign(self.modality)


class NormSet(FrozenModel):
    """The norms of one file, with their compiled expressions."""

    norms: tuple[Norm, ...] = Field(min_length=1)
    conflicts: ConflictRule | None = None  # None: the default rule (priority), not declared
    _source: Path | None = PrivateAttr(default=None)
    _file: str | None = PrivateAttr(default=None)
    _positions: PositionMap | None = PrivateAttr(default=None)
    _vocabulary: Vocabulary | None = PrivateAttr(default=None)
    _compiled: dict[tuple[int, str], CompiledExpression] = PrivateAttr(default_factory=dict)

    @model_validator(mode="after")
    def _unique_ids(self) -> NormSet:
        seen: set[str] = set()
        duplicates = []
        for index, norm in enumerate(self.norms):
            if norm.id in seen:
                duplicates.append((("norms", index, "id"), f"duplicate norm id '{norm.id}'"))
            seen.add(norm.id)
        if duplicates:
            raise Located(duplicates)
        return self

    @property
    def source_path(self) -> Path | None:
        """The file the norms were loaded from (absolute)."""
        return self._source

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(norm.id for norm in self.norms)

    @property
    def conflict_rule(self) -> str:
        """The declared conflict rule, or the default."""
        return self.conflicts or DEFAULT_CONFLICTS

    def index_of(self, norm: int | str) -> int:
        """The position of a norm given by position or id."""
        if isinstance(norm, int):
            if not 0 <= norm < len(self.norms):
                raise IndexError(f"no norm {norm}: there are {len(self.norms)}")
            return norm
        if norm not in self.ids:
            raise KeyError(f"no norm '{norm}' (norms: {', '.join(self.ids)})")
        return self.ids.index(norm)

    def compiled(self, norm: int | str, field: str) -> CompiledExpression:
        """A norm's compiled expression (``applies``, ``target``, ``activation`` or ``deactivation``)."""
        if field not in NORM_EXPRESSIONS:
            raise KeyError(f"'{field}' is no expression field (fields: {', '.join(NORM_EXPRESSIONS)})")
        key = (self.index_of(norm), field)
        if key not in self._compiled:
            self._compiled[key] = self._compile(*key, vocabulary=self._vocabulary)
        return self._compiled[key]

    def _compile(self, index: int, field: str, vocabulary: Vocabulary | None) -> CompiledExpression:
        norm, path = self.norms[index], ("norms", index, field)
        static, returns = NORM_EXPRESSIONS[field]
        pos = self._positions.values.get(path) if self._positions else None
        return compile_expression(
            norm.expression(field), file=self._file, field=field_name(path), allowed=vocabulary,
            static=static, kind=norm.for_each, pos=pos, returns=returns,
        )


def validation_problems(exc: ValidationError, model: type[BaseModel], locate: Locate, prefix: NodePath = ()) -> list[OntologyError]:
    """Every problem of a pydantic ValidationError, placed where the offending field was written."""
    problems = []
    for error in exc.errors():
        loc = tuple(error["loc"])
        cause = error.get("ctx", {}).get("error")
        if isinstance(cause, Located):
            problems += [_problem(prefix + loc + path, message, locate) for path, message in cause.problems]
        elif error["type"] == "missing":
            problems.append(_problem(prefix + loc, "required field is missing", locate, at=prefix + loc[:-1]))
        elif error["type"] == "extra_forbidden":
            choices = _fields_at(model, loc[:-1])
            problems.append(_problem(prefix + loc, f"unknown field '{loc[-1]}'{hint(str(loc[-1]), choices)}", locate))
        else:
            problems.append(_problem(prefix + loc, _message(error), locate))
    return problems


def _problem(path: NodePath, message: str, locate: Locate, at: NodePath | None = None) -> OntologyError:
    file, line, col = locate(path if at is None else at)
    return OntologyError(message, file=file, line=line, col=col, field=field_name(path))


def _message(error: Any) -> str:
    message = error["msg"].removeprefix("Value error, ")
    given = error.get("input")
    if error["type"] != "value_error" and isinstance(given, (str, int, float, bool)):
        message += f" (got {given!r})"
    return message


def _fields_at(model: type[BaseModel], loc: NodePath) -> list[str]:
    """The field names of the model found at ``loc`` below ``model``: for did-you-mean hints."""
    kind: Any = model
    for part in loc:
        kind = _child(kind, part)
    kind = _strip(kind)
    return list(kind.model_fields) if isinstance(kind, type) and issubclass(kind, BaseModel) else []


def _child(kind: Any, part: str | int) -> Any:
    kind = _strip(kind)
    if isinstance(kind, type) and issubclass(kind, BaseModel):
        info = kind.model_fields.get(part) if isinstance(part, str) else None
        return info.annotation if info else None
    args = get_args(kind)
    if get_origin(kind) is tuple and args:
        if len(args) == 2 and args[1] is Ellipsis:
            return args[0]
        return args[part] if isinstance(part, int) and part < len(args) else None
    return args[1] if get_origin(kind) is dict and len(args) == 2 else None


def _strip(kind: Any) -> Any:
    """Look through ``Annotated[...]`` and ``X | None``."""
    while get_origin(kind) is Annotated:
        kind = get_args(kind)[0]
    if get_origin(kind) in (Union, types.UnionType):
        options = [a for a in get_args(kind) if a is not type(None)]
        kind = options[0] if len(options) == 1 else None
    return kind


def load_norms(
    path: str | os.PathLike[str],
    vocabulary: Vocabulary | None = None,
    entity_kinds: Collection[str] | None = None,
) -> NormSet:
    """Load and check a norm file.

    Expressions are checked against ``vocabulary`` (a scenario's) and ``for_each`` against
    ``entity_kinds``; without a vocabulary only their syntax is checked.
    """
    return norms_from_doc(load_yaml(path), vocabulary, entity_kinds)


def norms_from_doc(doc: YamlDoc, vocabulary: Vocabulary | None = None, entity_kinds: Collection[str] | None = None) -> NormSet:
    def locate(path: NodePath) -> tuple[str | None, int | None, int | None]:
        return (doc.file, *doc.positions.locate(path))

    if not isinstance(doc.data, dict):
        line, col = doc.positions.locate(())
        raise OntologyError("a norm file is a mapping with a `norms:` list", file=doc.file, line=line, col=col)
    try:
        norm_set = NormSet.model_validate(doc.data)
    except ValidationError as exc:
        raise OntologyError("invalid norm file", problems=validation_problems(exc, NormSet, locate)) from None
    if vocabulary is not None and entity_kinds is None:
        entity_kinds = set(vocabulary.entity_fields)
    norm_set._source, norm_set._file = Path(doc.file).resolve(), doc.file
    norm_set._positions, norm_set._vocabulary = doc.positions, vocabulary
    problems = _check_norms(norm_set, entity_kinds, locate)
    if problems:
        raise OntologyError("invalid norm file", problems=problems)
    return norm_set


def _check_norms(norm_set: NormSet, entity_kinds: Collection[str] | None, locate: Locate) -> list[NormsimError]:
    """Unknown ``for_each`` kinds and bad expressions; compiles (and caches) every expression."""
    problems: list[NormsimError] = []
    for index, norm in enumerate(norm_set.norms):
        known_kind = entity_kinds is None or norm.for_each is None or norm.for_each in entity_kinds
        if not known_kind:
            kinds = ", ".join(sorted(entity_kinds)) or "none"
            message = f"'{norm.for_each}' is not an entity kind here (kinds: {kinds}){hint(norm.for_each, entity_kinds)}"
            problems.append(_problem(("norms", index, "for_each"), message, locate))
        for field in NORM_EXPRESSIONS:
            if norm.expression(field) is None:
                continue
            # With an unknown kind every self.<field> would be flagged too: check syntax only.
            vocabulary = norm_set._vocabulary if known_kind else None
            try:
                compiled = norm_set._compile(index, field, vocabulary)
            except NormsimError as exc:
                problems += exc.flatten()
                continue
            if known_kind:
                norm_set._compiled[(index, field)] = compiled
    return problems + _check_links(norm_set, locate)


def _check_links(norm_set: NormSet, locate: Locate) -> list[NormsimError]:
    """The fields that name other norms or belong to one modality: deadline, lifts, repair."""
    problems: list[NormsimError] = []
    by_id = {norm.id: norm for norm in norm_set.norms}
    for index, norm in enumerate(norm_set.norms):
        at = ("norms", index)
        if norm.deadline is not None and norm.modality != "obligation":
            problems.append(_problem(at + ("deadline",), f"a deadline is for obligations only ('{norm.id}' is {_a(norm.modality)})", locate))
        if norm.lifts and norm.modality != "permission":
            problems.append(_problem(at + ("lifts",), f"only a permission lifts prohibitions ('{norm.id}' is {_a(norm.modality)})", locate))
        for k, lifted in enumerate(norm.lifts):
            if lifted not in by_id:
                problems.append(_problem(at + ("lifts", k), f"lifts unknown norm '{lifted}'{hint(lifted, by_id)}", locate))
            elif by_id[lifted].modality != "prohibition":
                problems.append(_problem(at + ("lifts", k), f"lifts '{lifted}', {_a(by_id[lifted].modality)}: a permission lifts prohibitions only", locate))
        if norm.repair is None:
            continue
        repair = by_id.get(norm.repair)
        if norm.modality == "permission":
            problems.append(_problem(at + ("repair",), "a permission is never violated: repair is for obligations and prohibitions", locate))
        elif repair is None:
            problems.append(_problem(at + ("repair",), f"repair names unknown norm '{norm.repair}'{hint(norm.repair, by_id)}", locate))
        elif repair.for_each != norm.for_each:
            problems.append(_problem(at + ("repair",), f"repair '{repair.id}' binds to {repair.for_each or 'no kind'}, '{norm.id}' to "
                                     f"{norm.for_each or 'no kind'}: a repair activates the instance for the same entity, so both need the same for_each", locate))
    return problems + _repair_loops(norm_set, locate)


def conflict_warnings(norm_set: NormSet, overlap: Callable[[int, int, bool], bool] | None = None) -> list[str]:
    """``FILE:LINE:COL: warning: ...`` for each obligation and prohibition of equal priority that can be active
    together with overlapping targets while the file relies on the default ``conflicts`` rule.

    ``overlap(o, p, same_entity_too)``: whether norm o's and norm p's instances share target cells (a world's
    tables); without it, the same kind and the same target text. Two norms of one kind whose activations are
    each other's negation are never active together for one entity.
    """
    if norm_set.conflicts is not None:
        return []
    norms = norm_set.norms
    warnings = []
    for o, obligation in enumerate(norms):
        for p, prohibition in enumerate(norms):
            if (obligation.modality, prohibition.modality) != ("obligation", "prohibition") or obligation.priority != prohibition.priority:
                continue
            exclusive = obligation.for_each is not None and obligation.for_each == prohibition.for_each and \
                _negations(obligation.activation, prohibition.activation)
            if overlap is None:
                clash = not exclusive and obligation.for_each == prohibition.for_each and obligation.target == prohibition.target
            else:
                clash = overlap(o, p, not exclusive)
            if clash:
                warnings.append(_conflict_warning(norm_set, o, p))
    return warnings


def _conflict_warning(norm_set: NormSet, o: int, p: int) -> str:
    def where(index: int) -> tuple[str, int | None, int | None]:
        line, col = norm_set._positions.locate(("norms", index)) if norm_set._positions else (None, None)
        return norm_set._file or "<norms>", line, col

    file, line, col = where(o)
    p_file, p_line, _ = where(p)
    obligation, prohibition = norm_set.norms[o], norm_set.norms[p]
    return (f"{file}:{line}:{col}: warning: obligation '{obligation.id}' and prohibition '{prohibition.id}' ({p_file}:{p_line}) "
            f"can be active together on shared target cells at equal priority {obligation.priority}: declare `conflicts:` "
            f"(priority, the default, keeps both; prohibition_wins; obligation_wins)")


def _negations(a: str, b: str) -> bool:
    """Whether one activation is written as the other's negation (``x`` and ``!x`` or ``!(x)``)."""
    a, b = (text.replace(" ", "") for text in (a, b))
    return any(y in (f"!{x}", f"!({x})") for x, y in ((a, b), (b, a)))


def _a(modality: str) -> str:
    return f"an {modality}" if modality == "obligation" else f"a {modality}"


def _repair_loops(norm_set: NormSet, locate: Locate) -> list[NormsimError]:
    """A repair chain that comes back to a norm (a -> b -> a) would repair forever."""
    repairs = {norm.id: norm.repair for norm in norm_set.norms}
    problems, reported = [], set()
    for index, norm in enumerate(norm_set.norms):
        chain = [norm.id]
        while repairs.get(chain[-1]) in repairs and repairs[chain[-1]] not in chain:
            chain.append(repairs[chain[-1]])
        loop_back = repairs.get(chain[-1])
        if loop_back == norm.id and norm.id not in reported:
            reported.update(chain)
            message = f"repair chain loops: {' -> '.join(chain + [norm.id])}"
            problems.append(_problem(("norms", index, "repair"), message, locate))
    return problems
