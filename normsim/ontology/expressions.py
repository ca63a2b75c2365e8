"""CEL expressions of norm and scenario files, checked at load time against a world's vocabulary.

A world says which names an expression may use (its ``Vocabulary``) and registers
itself with ``register_world``; the ontology imports no world code.
"""
from __future__ import annotations

import difflib
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import cel
import pydantic

from normsim.errors import ExpressionError
from normsim.ontology.yamlio import Pos

FieldTypes = Mapping[str, type]

ROBOT_FIELDS: FieldTypes = {"x": int, "y": int, "at_goal": bool}
SELF_FIELDS: FieldTypes = {"x": int, "y": int, "index": int, "distance": float}
STATIC_SELF_FIELDS = ("x", "y", "index")
STATIC_NAMES = ("robot", "self")

_CEL_TYPE = {bool: "bool", int: "int", float: "double"}
_MACRO_VARIABLE = re.compile(r"\.\s*(?:exists_one|exists|all|map|filter)\s*\(\s*([A-Za-z_]\w*)\s*,")
_MEMBER = re.compile(r"(?<![\w.])([A-Za-z_]\w*)\s*\.\s*([A-Za-z_]\w*)")
_STRING = re.compile(r""""(?:[^"\\\n]|\\.)*"|'(?:[^'\\\n]|\\.)*'""")
_SYNTAX = re.compile(r"ERROR: <input>:(\d+):(\d+): (.+)")


@dataclass(frozen=True)
class Vocabulary:
    """The names a world's expressions may use, beyond the base ``robot``, ``self`` and ``t``.

    ``entity_fields`` gives each entity kind's fields (``self.<field>`` when a norm
    binds to that kind); ``globals`` gives further names, either an object with
    fields (``runner`` -> {x: float, ...}) or a plain value (``t`` -> int).
    """

    entity_fields: Mapping[str, FieldTypes] = field(default_factory=dict)
    globals: Mapping[str, FieldTypes | type] = field(default_factory=dict)

    def merge(self, other: Vocabulary) -> Vocabulary:
        """The union of two vocabularies: for checking a norm file no scenario names."""
        kinds = {k: dict(v) for k, v in self.entity_fields.items()}
        for kind, fields in other.entity_fields.items():
            kinds.setdefault(kind, {}).update(fields)
        names: dict[str, Any] = dict(self.globals)
        for name, value in other.globals.items():
            mine = names.get(name)
            names[name] = {**mine, **value} if isinstance(mine, Mapping) and isinstance(value, Mapping) else value
        return Vocabulary(kinds, names)

    def names(self, kind: str | None, static: bool) -> dict[str, FieldTypes | type]:
        """Every name an expression may use, with its fields (or its type)."""
        available: dict[str, FieldTypes | type] = {"robot": ROBOT_FIELDS, "t": int, **self.globals}
        if kind is not None:
            available["self"] = {**SELF_FIELDS, **self.entity_fields.get(kind, {})}
        if static:
            available = {n: v for n, v in available.items() if n in STATIC_NAMES}
            if "self" in available:
                available["self"] = {f: SELF_FIELDS[f] for f in STATIC_SELF_FIELDS}
        return available


@dataclass(frozen=True)
class WorldSchema:
    """What the ontology needs to know of a world to check a scenario and its norms."""

    vocabulary: Vocabulary
    humans: type[pydantic.BaseModel] | None
    entity_kinds: tuple[str, ...]
    actions: tuple[str, ...] | None = None  # the action names the world can simulate (None: unchecked)


WORLDS: dict[str, WorldSchema] = {}


def register_world(name: str, schema: WorldSchema) -> None:
    """Make a world known to the ontology; registering a name again replaces it."""
    WORLDS[name] = schema


def registered_vocabulary() -> Vocabulary | None:
    """The union of every registered world's vocabulary, or None when no world is registered."""
    merged: Vocabulary | None = None
    for schema in WORLDS.values():
        merged = schema.vocabulary if merged is None else merged.merge(schema.vocabulary)
    return merged


@dataclass(frozen=True)
class CompiledExpression:
    """A compiled CEL expression that remembers where in which file it was written."""

    source: str
    program: cel.Program
    file: str | None = None
    line: int | None = None
    col: int | None = None
    field: str | None = None

    def evaluate(self, env: dict[str, Any] | cel.Context) -> Any:
        """The expression's value in ``env`` (names to values; objects as dicts)."""
        try:
            return self.program.execute(env)
        except Exception as exc:  # the CEL core raises assorted types for runtime faults
            raise self.error(f"evaluation failed: {exc}") from exc

    def error(self, message: str) -> ExpressionError:
        """An error about this expression's value, at its position in its file."""
        return ExpressionError(message, file=self.file, line=self.line, col=self.col, field=self.field)

    def __reduce__(self):  # a cel.Program does not pickle: compile again on the other side
        return (_recompile, (self.source, self.file, self.line, self.col, self.field))


def _recompile(source: str, file: str | None, line: int | None, col: int | None, field: str | None) -> CompiledExpression:
    return CompiledExpression(source, cel.compile(source), file, line, col, field)


class _Locator:
    """Turns an offset in the expression into an error at the right file position."""

    def __init__(self, file: str | None, pos: Pos | None, field: str | None) -> None:
        self.file, self.pos, self.field = file, pos, field

    def error(self, offset: int, message: str) -> ExpressionError:
        line, col = self.pos.at(offset) if self.pos else (None, None)
        return ExpressionError(message, file=self.file, line=line, col=col, field=self.field)


def compile_expression(
    source: str,
    *,
    file: str | None = None,
    line: int | None = None,
    col: int | None = None,
    field: str | None = None,
    allowed: Vocabulary | None = None,
    static: bool = False,
    kind: str | None = None,
    pos: Pos | None = None,
    returns: tuple[type, ...] | None = None,
) -> CompiledExpression:
    """Compile ``source`` and check it against ``allowed`` (syntax only when None).

    ``kind`` is the entity kind ``self`` binds to (no ``self`` when None); ``static``
    expressions see only the robot and ``self``'s place; ``returns`` lists the Python
    types a trial evaluation may give. ``pos`` (from the YAML loader) places errors
    inside multi-line or quoted scalars; otherwise ``line``/``col`` is where ``source`` starts.
    """
    if pos is None and line is not None:
        pos = Pos(line, col or 1, ((0, line, col or 1),))
    where = _Locator(file, pos, field)
    program = _compile(source, where)
    start_line, start_col = pos.at(0) if pos else (None, None)
    compiled = CompiledExpression(source, program, file, start_line, start_col, field)
    if allowed is not None:
        available = allowed.names(kind, static)
        problems = _check_names(program, source, available, allowed.names(kind, False), static, where)
        if problems:
            raise ExpressionError("unknown names", problems=problems)
        _trial(compiled, available, returns, where)
    return compiled


def _compile(source: str, where: _Locator) -> cel.Program:
    try:
        return cel.compile(source)
    except ValueError as exc:
        found = _SYNTAX.search(str(exc))
        if found is None:
            raise where.error(0, f"CEL syntax error: {exc}") from None
        cel_line, cel_col, problem = int(found[1]), int(found[2]), found[3]
        offset = sum(len(text) + 1 for text in source.split("\n")[: cel_line - 1]) + cel_col - 1
        raise where.error(offset, f"CEL {problem[0].lower()}{problem[1:]}") from None


def _check_names(
    program: cel.Program,
    source: str,
    available: Mapping[str, FieldTypes | type],
    everything: Mapping[str, FieldTypes | type],
    static: bool,
    where: _Locator,
) -> list[ExpressionError]:
    """Names and ``object.field`` uses that the vocabulary does not have."""
    # String literals are blanked (same length) so their text is not taken for names.
    code = _STRING.sub(lambda m: " " * len(m[0]), source)
    bound = set(_MACRO_VARIABLE.findall(code))
    problems = []
    for name in sorted(set(program.variables()) - bound):
        if name not in available:
            problems.append(where.error(_find_name(code, name), _unknown_name(name, everything, static, where.field)))
    for found in _MEMBER.finditer(code):
        name, member = found[1], found[2]
        fields = available.get(name)
        if name in bound or not isinstance(fields, Mapping) or member in fields:
            continue
        problems.append(where.error(found.start(), _unknown_field(name, member, everything, static, where.field)))
    return sorted(problems, key=lambda p: (p.line or 0, p.col or 0))


def _find_name(code: str, name: str) -> int:
    found = re.search(rf"(?<![\w.]){re.escape(name)}\b", code)
    return found.start() if found else 0


def _static_message(field: str | None) -> str:
    short = (field or "expression").rsplit(".", 1)[-1]
    return f"`{short}` may only use robot and self.x/self.y/self.index: it is evaluated once per robot cell"


def _unknown_name(name: str, everything: Mapping[str, Any], static: bool, field: str | None) -> str:
    if static and name in everything:
        return _static_message(field)
    if name == "self" and "self" not in everything:
        return "unknown name 'self': it is bound only with for_each"
    return f"unknown name '{name}' (known: {', '.join(sorted(everything))}){hint(name, everything)}"


def _unknown_field(name: str, member: str, everything: Mapping[str, Any], static: bool, field: str | None) -> str:
    fields = everything.get(name)
    if static and isinstance(fields, Mapping) and member in fields:
        return _static_message(field)
    known = sorted(fields) if isinstance(fields, Mapping) else []
    suggestion = hint(f"{name}.{member}", [f"{name}.{f}" for f in known])
    return f"unknown field '{name}.{member}' (fields of {name}: {', '.join(known)}){suggestion}"


def hint(word: str, choices: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for a near miss, else nothing."""
    close = difflib.get_close_matches(word, list(choices), n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _sample(available: Mapping[str, FieldTypes | type], truth: bool) -> dict[str, Any]:
    """A made-up environment of the right types, for a trial evaluation."""
    def value(kind: type) -> Any:
        return kind(truth) if kind in (bool, int, float) else None
    return {
        name: {f: value(t) for f, t in spec.items()} if isinstance(spec, Mapping) else value(spec)
        for name, spec in available.items()
    }


def _trial(compiled: CompiledExpression, available: Mapping[str, Any], returns: tuple[type, ...] | None, where: _Locator) -> None:
    """Evaluate on sample states so that type errors show at load time (best effort)."""
    for truth in (False, True):
        try:
            result = compiled.program.execute(_sample(available, truth))
        except TypeError as exc:
            advice = "CEL never mixes int and double: write 1.0, or double(x)"
            raise where.error(0, f"type error: {_first_sentence(str(exc))} ({advice})") from None
        except Exception:  # e.g. a division by the sample's zero: not a load-time fault
            continue
        if returns is not None and not isinstance(result, returns):
            wanted = " or ".join(_CEL_TYPE.get(t, t.__name__) for t in returns)
            got = _CEL_TYPE.get(type(result), type(result).__name__)
            raise where.error(0, f"must give {wanted}, but gives {got}")


def _first_sentence(text: str) -> str:
    head, dot, _ = text.partition(". ")
    return head + dot.strip()
