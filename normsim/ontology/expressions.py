"""CEL expressions of norm and scenario files, checked at load time against a scenario's vocabulary.

A scenario's entity declarations say which names an expression may use (its
``Vocabulary``); every expression is compiled twice: by the ``cel`` package (the
language's own syntax check) and by ``normsim.ontology.vector`` (strict types, and
the vectorised form that evaluates it for every entity of a kind at once).
"""
from __future__ import annotations

import difflib
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import cel

from normsim.errors import ExpressionError
from normsim.ontology import vector
from normsim.ontology.yamlio import Pos

FieldTypes = Mapping[str, type]

ROBOT_FIELDS: FieldTypes = {"x": int, "y": int, "at_goal": bool}
GRID_FIELDS: FieldTypes = {"width": int, "height": int}
SELF_FIELDS: FieldTypes = {"x": int, "y": int, "index": int, "distance": float}
STATIC_SELF_FIELDS = ("x", "y", "index")
STATIC_NAMES = ("robot", "self", "params", "N", "grid")

_CEL_TYPE = {bool: "bool", int: "int", float: "double", str: "string"}
_VECTOR_TYPE = {bool: vector.BOOL, int: vector.INT, float: vector.DOUBLE, str: vector.STRING}
_MACRO_VARIABLE = re.compile(r"\.\s*(?:exists_one|exists|all|map|filter)\s*\(\s*([A-Za-z_]\w*)\s*,")
_MEMBER = re.compile(r"(?<![\w.])([A-Za-z_]\w*)\s*\.\s*([A-Za-z_]\w*)")
_STRING = re.compile(r""""(?:[^"\\\n]|\\.)*"|'(?:[^'\\\n]|\\.)*'""")
_SYNTAX = re.compile(r"ERROR: <input>:(\d+):(\d+): (.+)")


@dataclass(frozen=True)
class Vocabulary:
    """The names a scenario's expressions may use, beyond the base ``robot``, ``t`` and ``N``.

    ``entity_fields`` gives each entity kind's fields (``self.<field>`` when a norm
    binds to that kind); ``globals`` gives further names, either an object with
    fields (``params``, a single entity such as ``runner``) or a plain value;
    ``lists`` names the kinds that dynamic expressions see as lists (``guest.exists(g, g.wants)``).
    """

    entity_fields: Mapping[str, FieldTypes] = field(default_factory=dict)
    globals: Mapping[str, FieldTypes | type] = field(default_factory=dict)
    lists: tuple[str, ...] = ()

    def names(self, kind: str | None, static: bool) -> dict[str, FieldTypes | type]:
        """Every name an expression may use, with its fields (or its type); lists excluded."""
        available: dict[str, FieldTypes | type] = {"robot": ROBOT_FIELDS, "t": int, "N": int, "grid": GRID_FIELDS,
                                                   **self.globals}
        if kind is not None:
            available["self"] = {**SELF_FIELDS, **self.entity_fields.get(kind, {})}
        if static:
            available = {n: v for n, v in available.items() if n in STATIC_NAMES}
            if "self" in available:  # a moving kind's place has its declared type (the marathon runner's is a float)
                own = self.entity_fields.get(kind, {})
                available["self"] = {f: own.get(f, SELF_FIELDS[f]) for f in STATIC_SELF_FIELDS}
        return available

    def vector_types(self, kind: str | None, static: bool, extra: Mapping[str, FieldTypes | type] | None = None) -> dict[str, Any]:
        """The same names as ``normsim.ontology.vector`` types, with the kinds' lists for dynamic expressions."""
        available = {**self.names(kind, static), **(extra or {})}
        types: dict[str, Any] = {name: _vector_type(spec) for name, spec in available.items()}
        if not static:
            for name in self.lists:
                types.setdefault(name, vector.ListOf(_vector_type(dict(self.entity_fields[name]))))
        return types


def _vector_type(spec: FieldTypes | type) -> Any:
    if isinstance(spec, Mapping):
        return vector.Object({name: _VECTOR_TYPE[kind] for name, kind in spec.items()})
    return _VECTOR_TYPE[spec]


@dataclass(frozen=True)
class CompiledExpression:
    """A compiled CEL expression that remembers where in which file it was written."""

    source: str
    program: cel.Program
    file: str | None = None
    line: int | None = None
    col: int | None = None
    field: str | None = None
    vector: vector.VectorExpression | None = None  # the typed, vectorised form (with a vocabulary)
    types: Mapping[str, Any] | None = None  # the names it was compiled against

    def evaluate(self, env: dict[str, Any] | cel.Context) -> Any:
        """The expression's value in ``env`` (names to values; objects as dicts), by the ``cel`` package."""
        try:
            return self.program.execute(env)
        except Exception as exc:  # the CEL core raises assorted types for runtime faults
            raise self.error(f"evaluation failed: {exc}") from exc

    def __call__(self, env: Mapping[str, Any], rows: int | None = None) -> Any:
        """The vectorised value: one per row when ``env`` holds arrays of ``rows`` entities."""
        if self.vector is None:
            raise self.error("compiled without a vocabulary: no vectorised form")
        try:
            return self.vector(env, rows)
        except vector.ExprError as exc:
            raise self.error(f"evaluation failed: {exc.message}") from None

    def error(self, message: str) -> ExpressionError:
        """An error about this expression's value, at its position in its file."""
        return ExpressionError(message, file=self.file, line=self.line, col=self.col, field=self.field)

    def __reduce__(self):  # neither form pickles: compile again on the other side
        return (_recompile, (self.source, self.file, self.line, self.col, self.field, self.types))


def _recompile(source: str, file: str | None, line: int | None, col: int | None, field: str | None,
               types: Mapping[str, Any] | None = None) -> CompiledExpression:
    typed = vector.compile_vector(source, types) if types is not None else None
    return CompiledExpression(source, cel.compile(source), file, line, col, field, typed, types)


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
    extra: Mapping[str, FieldTypes | type] | None = None,
) -> CompiledExpression:
    """Compile ``source`` and check it against ``allowed`` (syntax only when None).

    ``kind`` is the entity kind ``self`` binds to (no ``self`` when None); ``static``
    expressions see only the robot, ``self``'s place, ``params`` and ``N``; ``extra`` adds
    names (``action`` in a rule); ``returns`` lists the Python types the value may have.
    ``pos`` (from the YAML loader) places errors inside multi-line or quoted scalars;
    otherwise ``line``/``col`` is where ``source`` starts.
    """
    if pos is None and line is not None:
        pos = Pos(line, col or 1, ((0, line, col or 1),))
    where = _Locator(file, pos, field)
    try:  # first, so that neither compiler recurses without bound (and cel's nesting limit is said in words)
        vector.check_nesting(source)
    except vector.ExprTooDeep as exc:
        raise where.error(exc.offset, exc.message) from None
    program = _compile(source, where)
    start_line, start_col = pos.at(0) if pos else (None, None)
    if allowed is None:
        return CompiledExpression(source, program, file, start_line, start_col, field)
    available = {**allowed.names(kind, static), **(extra or {})}
    everything = {**allowed.names(kind, False), **(extra or {})}
    problems = _check_names(program, source, available, everything, static, set(allowed.lists), where)
    if problems:
        raise ExpressionError("unknown names", problems=problems)
    types = allowed.vector_types(kind, static, extra)
    try:
        typed = vector.compile_vector(source, types)
    except vector.ExprError as exc:
        raise where.error(exc.offset, exc.message) from None
    if returns is not None and _python_type(typed.type) not in returns:
        wanted = " or ".join(_CEL_TYPE.get(t, t.__name__) for t in returns)
        raise where.error(0, f"must give {wanted}, but gives {typed.type}")
    return CompiledExpression(source, program, file, start_line, start_col, field, typed, types)


def _python_type(kind: Any) -> type:
    return next(python for python, typed in _VECTOR_TYPE.items() if typed == kind)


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
    lists: set[str],
    where: _Locator,
) -> list[ExpressionError]:
    """Names and ``object.field`` uses that the vocabulary does not have (lists: the vector compiler checks them)."""
    # String literals are blanked (same length) so their text is not taken for names.
    code = _STRING.sub(lambda m: " " * len(m[0]), source)
    bound = set(_MACRO_VARIABLE.findall(code))
    problems = []
    for name in sorted(set(program.variables()) - bound):
        if name not in available and (static or name not in lists):
            known = {**everything, name: None} if static and name in lists else everything  # a kind's list: a moving place
            problems.append(where.error(_find_name(code, name), _unknown_name(name, known, static, where.field)))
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
    return (f"`{short}` may only use robot, self.x/self.y/self.index, params and N: it is evaluated once per robot cell "
            f"(and per place of a moving self: to follow a moving entity's place, bind it with for_each)")


def _unknown_name(name: str, everything: Mapping[str, Any], static: bool, field: str | None) -> str:
    if static and (name in everything):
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
