"""A vectorised evaluator for a subset of CEL: one evaluation gives a rule's value for every instance.

Why: the ``cel`` package evaluates one expression for one environment at a time, and
turning Python dicts into a ``cel.Context`` costs ~20 us a call. A simulator that checks
rules for 5-50 entities every step needs one evaluation for all of them: here names hold
numpy arrays with one value per row (per instance of an entity kind), and an expression
compiles once into a tree of small closures over numpy operations.

Same semantics as the ``cel`` package on the subset below (``tests/ontology/test_vector.py``
checks this row by row against ``cel``), with CEL's strict static typing checked at
compile time:

- literals: int (``3``, ``0x1f``, ``-3``), double (``3.0``, ``1e-9``), bool, strings
  ('...' or "..." with escapes; raw ``r'...'``);
- names, fields ``a.b`` and ``a['b']`` of an ``Object``;
- ``? :``, ``||``, ``&&``, ``== != < <= > >=``, ``+ -``, ``* / %``, unary ``! -``;
- ``double(x)``, ``int(x)`` (double -> int truncates toward zero);
- on a ``ListOf`` name: ``L.exists(v, p)``, ``L.all(v, p)``, ``L.exists_one(v, p)``,
  ``L.filter(v, p).size()``, ``L.size()``, ``size(L)``; macros may nest.

Where it differs from CEL (documented choices, not accidents):

- ``&&``, ``||`` and the macros short-circuit left to right: an error (an int division
  by zero) in a part whose value is needed raises, even where CEL's commutative logic
  would let the other side absorb it (CEL: ``1/0 == 1 || true`` is true; here it raises).
- int64 overflow raises, as in CEL, but for every row an operation computes: also in a
  branch of ``? :`` or a side of ``&&``/``||`` that a row does not need (so that int
  arithmetic stays a plain numpy operation, with no row mask, and can be tabulated). An
  overflow of constants (``9223372036854775807 + 1``) is an error at compile time.
- Expressions are bounded: at most MAX_NESTING levels of parentheses, unary operators,
  calls and ``? :`` inside each other, and a tree at most MAX_HEIGHT operators tall
  (``a || b || ...`` with MAX_HEIGHT terms), so that neither parsing nor evaluation
  recurses without bound. ``VectorExpression.cost`` estimates the values an evaluation
  touches, for callers to bound with the list sizes known.
- ``.5`` is rejected (write ``0.5``), though CEL's grammar accepts it.

Row-valued inputs inside macros get one axis per enclosing macro, the innermost list's
axis last, so that numpy broadcasting lines rows up with elements and each macro reduces
the last axis. A row mask is passed down only into parts that can raise (int ``/``,
``%``, ``int(double)``), so that ``n != 0 ? m / n : 0`` never raises.
"""
from __future__ import annotations

import contextlib
import difflib
import enum
import operator
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Union

import numpy as np

__all__ = [
    "BOOL", "INT", "DOUBLE", "STRING", "ScalarType", "Object", "ListOf",
    "VectorExpression", "compile_vector", "check_nesting", "ExprError", "ExprEvaluationError", "ExprOverflowError",
    "ExprTooDeep",
]


class ScalarType(enum.Enum):
    BOOL = "bool"
    INT = "int"
    DOUBLE = "double"
    STRING = "string"

    def __str__(self) -> str:
        return self.value


BOOL, INT, DOUBLE, STRING = ScalarType.BOOL, ScalarType.INT, ScalarType.DOUBLE, ScalarType.STRING


@dataclass(frozen=True)
class Object:
    """A map with typed fields (``robot``, ``self``): each field a scalar or one value per row."""

    fields: Mapping[str, ScalarType]

    def __str__(self) -> str:
        return "object"


@dataclass(frozen=True)
class ListOf:
    """All M instances of an entity kind: at run time a mapping field -> array of length M."""

    element: Object

    def __str__(self) -> str:
        return "list"


Type = Union[ScalarType, Object, ListOf]


class ExprError(Exception):
    """A problem with an expression, at ``offset`` (0-based) in its source."""

    def __init__(self, message: str, offset: int) -> None:
        self.message = message
        self.offset = offset
        super().__init__(message)


class ExprEvaluationError(ExprError):
    """A fault while evaluating (an int division by zero), at the operator's offset."""


class ExprOverflowError(ExprEvaluationError):
    """An int result outside int64 (CEL's ints are 64-bit and overflow is an error)."""


class ExprTooDeep(ExprError):
    """An expression nested deeper or taller than the parser and compiler allow."""


MAX_NESTING = 32  # parentheses, unary operators, calls and ?: inside each other (the parser recurses per level)
MAX_HEIGHT = 100  # operators on the longest path from the root (the compiler and evaluator recurse per level)


# --------------------------------------------------------------------------- lexer

_KEYWORDS = {"true", "false", "null", "in"}
_RESERVED = {
    "as", "break", "const", "continue", "else", "for", "function", "if", "import",
    "let", "loop", "package", "namespace", "return", "var", "void", "while",
}
_OPERATORS = ("==", "!=", "<=", ">=", "&&", "||", "<", ">", "+", "-", "*", "/", "%",
              "!", "?", ":", ".", ",", "(", ")", "[", "]", "{", "}")
_ESCAPES = {"\\": "\\", "?": "?", '"': '"', "'": "'", "`": "`", "a": "\a", "b": "\b",
            "f": "\f", "n": "\n", "r": "\r", "t": "\t", "v": "\v"}
_INT_MIN, _INT_MAX = -(2**63), 2**63 - 1
SUBSET = ("supported: literals, names, a.b, a['b'], ?:, ||, &&, == != < <= > >=, + - * / %, ! -, "
          "double(), int(), and on lists exists, all, exists_one, filter(...).size(), size()")


@dataclass(frozen=True)
class _Token:
    kind: str  # 'int', 'double', 'string', 'ident', 'op', 'end'
    text: str
    offset: int
    value: Any = None


def _tokens(source: str) -> list[_Token]:
    out: list[_Token] = []
    i, n = 0, len(source)
    while i < n:
        c = source[i]
        if c.isspace():
            i += 1
        elif c.isdigit() or (c == "." and i + 1 < n and source[i + 1].isdigit()):
            if c == ".":
                raise ExprError("a double needs a digit before the point: write 0.5, not .5", i)
            token, i = _number(source, i)
            out.append(token)
        elif c.isalpha() or c == "_":
            j = i
            while j < n and (source[j].isalnum() or source[j] == "_"):
                j += 1
            word = source[i:j]
            if j < n and source[j] in "'\"" and word in ("r", "R", "b", "B", "rb", "br", "RB", "BR", "Rb", "bR", "rB", "Br"):
                if "b" in word.lower():
                    raise ExprError(f"bytes literals are not supported ({SUBSET})", i)
                token, i = _string(source, j, raw=True, start=i)
                out.append(token)
                continue
            if word in _RESERVED:
                raise ExprError(f"'{word}' is a reserved word in CEL and cannot be a name", i)
            out.append(_Token("ident", word, i))
            i = j
        elif c in "'\"":
            token, i = _string(source, i, raw=False, start=i)
            out.append(token)
        else:
            op = next((o for o in _OPERATORS if source.startswith(o, i)), None)
            if op is None:
                hints = {"=": "'=' is not an operator: write '=='", "&": "write '&&' for and",
                         "|": "write '||' for or"}
                raise ExprError(hints.get(c, f"unexpected character {c!r}"), i)
            out.append(_Token("op", op, i))
            i += len(op)
    out.append(_Token("end", "end of expression", n))
    return out


def _number(source: str, i: int) -> tuple[_Token, int]:
    n, start = len(source), i
    if source.startswith(("0x", "0X"), i):
        i += 2
        while i < n and source[i] in "0123456789abcdefABCDEF":
            i += 1
        text, value, kind = source[start:i], int(source[start + 2:i] or "x", 16) if i > start + 2 else None, "int"
        if value is None:
            raise ExprError("a hex literal needs digits after 0x", start)
    else:
        while i < n and source[i].isdigit():
            i += 1
        kind = "int"
        if i + 1 < n and source[i] == "." and source[i + 1].isdigit():
            kind, i = "double", i + 1
            while i < n and source[i].isdigit():
                i += 1
        if i < n and source[i] in "eE":
            j = i + 1 + (i + 1 < n and source[i + 1] in "+-")
            if j < n and source[j].isdigit():
                kind, i = "double", j
                while i < n and source[i].isdigit():
                    i += 1
        text = source[start:i]
        value = float(text) if kind == "double" else int(text)
    if i < n and source[i] in "uU" and kind == "int":
        raise ExprError(f"uint literals ({text}u) are not supported: the subset has bool, int, double, string", start)
    if i < n and (source[i].isalnum() or source[i] == "_"):
        raise ExprError(f"malformed number {source[start:i + 1]!r}", start)
    return _Token(kind, text, start, value), i


def _string(source: str, i: int, raw: bool, start: int) -> tuple[_Token, int]:
    quote, n = source[i], len(source)
    if source.startswith(quote * 3, i):
        raise ExprError(f"triple-quoted strings are not supported ({SUBSET})", start)
    i += 1
    chars: list[str] = []
    while True:
        if i >= n or source[i] == "\n":
            raise ExprError("unterminated string", start)
        c = source[i]
        if c == quote:
            return _Token("string", source[start:i + 1], start, "".join(chars)), i + 1
        if c == "\\" and not raw:
            char, i = _escape(source, i)
            chars.append(char)
            continue
        if c == "\\" and raw and i + 1 < n and source[i + 1] == quote:
            chars.append(c)  # a raw string still cannot hold its own quote
            i += 1
        chars.append(source[i])
        i += 1


def _escape(source: str, i: int) -> tuple[str, int]:
    e = source[i + 1:i + 2]
    if e in _ESCAPES:
        return _ESCAPES[e], i + 2
    width = {"x": 2, "X": 2, "u": 4, "U": 8}.get(e)
    digits = source[i + 2:i + 2 + width] if width else source[i + 1:i + 4]
    try:
        if width and len(digits) == width:
            return chr(int(digits, 16)), i + 2 + width
        if not width and len(digits) == 3 and digits[0] in "0123":
            return chr(int(digits, 8)), i + 4
    except ValueError:
        pass
    raise ExprError(f"unknown escape '\\{e}' in a string", i)


# -------------------------------------------------------------------------- parser

@dataclass(frozen=True)
class _Node:
    kind: str  # 'lit', 'name', 'member', 'call', 'unary', 'binary', 'cond'
    offset: int
    value: Any = None  # literal value, name, field, function or operator
    args: tuple[_Node, ...] = ()
    type: ScalarType | None = None  # a literal's type
    target: _Node | None = None  # member's object, a method call's receiver
    height: int = 1  # operators on the longest path down from here

    def __post_init__(self) -> None:
        below = [n.height for n in (*self.args, self.target) if n is not None]
        if below:
            object.__setattr__(self, "height", 1 + max(below))
            if self.height > MAX_HEIGHT:
                raise ExprTooDeep(f"expression nested more than {MAX_HEIGHT} deep (split it, or use a macro "
                                  f"such as L.exists(v, ...))", self.offset)


class _Parser:
    """Recursive descent over CEL's grammar, lowest precedence first."""

    def __init__(self, source: str) -> None:
        self.tokens = _tokens(source)
        self.at = 0
        self.nesting = 0

    @contextlib.contextmanager
    def nested(self):
        """One level deeper: refused past MAX_NESTING, before Python's own recursion limit."""
        self.nesting += 1
        if self.nesting > MAX_NESTING:
            raise ExprTooDeep(f"expression nested more than {MAX_NESTING} deep (parentheses, unary operators, "
                              f"calls and ? : inside each other)", self.token.offset)
        try:
            yield
        finally:
            self.nesting -= 1

    @property
    def token(self) -> _Token:
        return self.tokens[self.at]

    def take(self, *texts: str) -> _Token | None:
        token = self.token
        if token.kind == "op" and token.text in texts:
            self.at += 1
            return token
        return None

    def expect(self, text: str, what: str) -> _Token:
        token = self.take(text)
        if token is None:
            raise ExprError(f"expected '{text}' {what}, got {self.describe()}", self.token.offset)
        return token

    def describe(self) -> str:
        token = self.token
        return token.text if token.kind == "end" else f"'{token.text}'"

    def parse(self) -> _Node:
        node = self.expression()
        if self.token.kind != "end":
            if self.token.kind == "ident" and self.token.text == "in":
                raise ExprError(f"'in' is not supported ({SUBSET})", self.token.offset)
            raise ExprError(f"unexpected {self.describe()} after a complete expression", self.token.offset)
        return node

    def expression(self) -> _Node:
        with self.nested():
            return self.conditional()

    def conditional(self) -> _Node:
        node = self.binary(0)
        question = self.take("?")
        if question is None:
            return node
        then = self.binary(0)
        self.expect(":", "in a conditional 'c ? a : b'")
        return _Node("cond", question.offset, "?:", (node, then, self.expression()))

    _LEVELS = (("||",), ("&&",), ("==", "!=", "<", "<=", ">", ">="), ("+", "-"), ("*", "/", "%"))

    def binary(self, level: int) -> _Node:
        if level == len(self._LEVELS):
            return self.unary()
        node = self.binary(level + 1)
        while (op := self.take(*self._LEVELS[level])) is not None:
            node = _Node("binary", op.offset, op.text, (node, self.binary(level + 1)))
        if self.token.kind == "ident" and self.token.text == "in":
            raise ExprError(f"'in' is not supported ({SUBSET})", self.token.offset)
        return node

    def unary(self) -> _Node:
        op = self.take("!", "-")
        if op is None:
            return self.member()
        if op.text == "-" and self.token.kind in ("int", "double"):
            literal = self.token  # a negative literal: -9223372036854775808 is an int
            if self.tokens[self.at + 1].text not in (".", "["):
                self.at += 1
                return self.literal(literal, -literal.value, op.offset)
        with self.nested():
            return _Node("unary", op.offset, op.text, (self.unary(),))

    def member(self) -> _Node:
        node = self.primary()
        while True:
            if self.take(".") is not None:
                name = self.token
                if name.kind != "ident":
                    raise ExprError(f"expected a field name after '.', got {self.describe()}", name.offset)
                self.at += 1
                if self.take("(") is not None:
                    node = _Node("call", name.offset, name.text, self.arguments(), target=node)
                else:
                    node = _Node("member", name.offset, name.text, target=node)
            elif self.take("[") is not None:
                key = self.token
                if key.kind != "string" or self.tokens[self.at + 1].text != "]":
                    raise ExprError("only a string literal key is supported in a['field'] (no list indexing)", key.offset)
                self.at += 2
                node = _Node("member", key.offset, key.value, target=node)
            else:
                return node

    def arguments(self) -> tuple[_Node, ...]:
        if self.take(")") is not None:
            return ()
        args = [self.expression()]
        while self.take(",") is not None:
            args.append(self.expression())
        self.expect(")", "to close the argument list")
        return tuple(args)

    def primary(self) -> _Node:
        token = self.token
        if token.kind == "ident":
            self.at += 1
            if token.text in ("true", "false"):
                return _Node("lit", token.offset, token.text == "true", type=BOOL)
            if token.text == "null":
                raise ExprError(f"null is not supported ({SUBSET})", token.offset)
            if token.text == "in":
                raise ExprError(f"'in' is not supported ({SUBSET})", token.offset)
            if self.take("(") is not None:
                return _Node("call", token.offset, token.text, self.arguments())
            return _Node("name", token.offset, token.text)
        if token.kind in ("int", "double"):
            self.at += 1
            return self.literal(token, token.value, token.offset)
        if token.kind == "string":
            self.at += 1
            return _Node("lit", token.offset, token.value, type=STRING)
        if self.take("(") is not None:
            node = self.expression()
            self.expect(")", "to close '('")
            return node
        if token.text in ("[", "{"):
            what = "list" if token.text == "[" else "map"
            raise ExprError(f"{what} literals are not supported ({SUBSET})", token.offset)
        if token.text == ".":
            raise ExprError("a leading '.' (a qualified name) is not supported", token.offset)
        raise ExprError(f"expected a value, got {self.describe()}", token.offset)

    def literal(self, token: _Token, value: Any, offset: int) -> _Node:
        if token.kind == "double":
            return _Node("lit", offset, float(value), type=DOUBLE)
        if not _INT_MIN <= value <= _INT_MAX:
            raise ExprError(f"int literal {token.text} is out of the int64 range", offset)
        return _Node("lit", offset, value, type=INT)


# ------------------------------------------------------------------ run-time helpers

Env = Mapping[str, Any]
Mask = Any  # None (every row needed) or a bool array broadcastable to the values
Runner = Callable[[Env, Mask], Any]


def _py(value: Any) -> Any:
    """numpy scalars as Python scalars, so that scalar-only work stays in plain Python."""
    return value.item() if isinstance(value, np.generic) else value


def _needed(bad: Any, mask: Mask) -> bool:
    """Whether a faulty value is at a row whose value matters."""
    return bool(np.any(bad if mask is None else bad & mask))


def _overflow(op: str, offset: int) -> ExprOverflowError:
    return ExprOverflowError(f"int overflow in '{op}' (CEL ints are 64-bit: -2**63 .. 2**63 - 1)", offset)


def _checked(value: int, op: str, offset: int) -> int:
    if not _INT_MIN <= value <= _INT_MAX:
        raise _overflow(op, offset)
    return value


def _wrapped(op: str, a: np.ndarray, b: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Where numpy's int64 result ``r = a op b`` wrapped around (two's complement)."""
    if op == "+":
        return ((a ^ r) & (b ^ r)) < 0
    if op == "-":
        return ((a ^ b) & (a ^ r)) < 0
    divisor = np.where(b == 0, 1, b)  # a product divided by a non-zero factor gives the other one back, unless it wrapped
    return ((b != 0) & (r // divisor != a)) | ((a == _INT_MIN) & (b == -1)) | ((b == _INT_MIN) & (a == -1))


def _int64(x: Any) -> Any:
    """An array operand as int64 (a Python int stays one: numpy treats it as an int64 scalar)."""
    return x if not isinstance(x, np.ndarray) or x.dtype == np.int64 else x.astype(np.int64)


def _may_wrap(op: str, a: Any, b: Any) -> bool:
    """Whether ``a op b`` could leave int64 on some row, from the operands' extremes alone (one or two
    reductions, where the exact test costs several passes over the rows); True sends it to ``_wrapped``.

    A scalar operand (the common ``n + 1``) needs one extreme of the array: the one it pushes outwards."""
    if op != "*" and not isinstance(b, np.ndarray):
        shift = int(b) if op == "+" else -int(b)
        return int(a.max()) > _INT_MAX - shift if shift > 0 else int(a.min()) < _INT_MIN - shift
    if op == "+" and not isinstance(a, np.ndarray):
        return _may_wrap(op, b, a)
    largest = _magnitude(a), _magnitude(b)
    return (largest[0] * largest[1] if op == "*" else largest[0] + largest[1]) > _INT_MAX


def _magnitude(x: Any) -> int:
    """The largest |value| of an int operand, exactly (Python ints: -(-2**63) does not wrap)."""
    if isinstance(x, np.ndarray):
        return max(int(x.max()), -int(x.min()))
    return abs(int(x))


_EXACT = {"+": operator.add, "-": operator.sub, "*": operator.mul}


def _int_arithmetic(op: str, offset: int) -> Callable[[Any, Any], Any]:
    """CEL int ``+ - *``: exact, and an error where the result leaves int64."""
    exact = _EXACT[op]

    def compute(a: Any, b: Any) -> Any:
        if type(a) is int and type(b) is int:  # the commonest case, first: Python ints are exact
            return _checked(exact(a, b), op, offset)
        if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            a, b = _int64(a), _int64(b)
            r = exact(a, b)  # int64 arrays wrap silently (numpy warns only for scalars)
            if r.size and _may_wrap(op, a, b):
                with np.errstate(all="ignore"):
                    if _wrapped(op, np.asarray(a), np.asarray(b), r).any():
                        raise _overflow(op, offset)
            return r
        return _checked(exact(_py(a), _py(b)), op, offset)  # Python ints: exact, then range-checked

    return compute


def _int_negator(offset: int) -> Callable[[Any], Any]:
    def negate(a: Any) -> Any:
        if isinstance(a, np.ndarray):
            if (a == _INT_MIN).any():
                raise _overflow("-", offset)
            return -a
        return _checked(-_py(a), "-", offset)

    return negate


def _truncating_div(a: int, b: int, offset: int) -> int:
    q = abs(a) // abs(b)
    return _checked(q if (a < 0) == (b < 0) else -q, "/", offset)


def _remainder(a: int, b: int) -> int:
    r = abs(a) % abs(b)
    return r if a >= 0 else -r


def _int_divider(offset: int, modulo: bool) -> Callable[[Any, Any, Mask], Any]:
    """CEL int ``/`` (toward zero) or ``%`` (dividend's sign); a needed zero divisor raises."""
    what = "modulo" if modulo else "division"

    def divide(a: Any, b: Any, mask: Mask) -> Any:
        if isinstance(b, np.ndarray):
            zero = b == 0
            if zero.any():
                if _needed(zero, mask):
                    raise ExprEvaluationError(f"integer {what} by zero", offset)
                b = np.where(zero, 1, b)  # rows nobody reads: a safe divisor keeps numpy quiet
        elif b == 0:
            if _needed(True, mask):
                raise ExprEvaluationError(f"integer {what} by zero", offset)
            return 0
        if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            if not modulo and np.any((np.asarray(a) == _INT_MIN) & (np.asarray(b) == -1)):
                raise _overflow("/", offset)  # -2**63 / -1 is 2**63
            r = np.fmod(a, b)
            return r if modulo else (a - r) // b  # a - r is a multiple of b: exact
        return _remainder(a, b) if modulo else _truncating_div(a, b, offset)

    return divide


def _double_div(a: Any, b: Any) -> Any:
    try:
        return a / b  # arrays: IEEE inf/nan (warnings silenced around the evaluation)
    except ZeroDivisionError:  # Python floats: the IEEE value numpy would give
        if a != a or a == 0:
            return float("nan")
        return float("inf") if (a > 0) == (np.copysign(1.0, b) > 0) else float("-inf")


def _int_converter(offset: int) -> Callable[[Any, Mask], Any]:
    """CEL ``int(double)``: truncates toward zero; NaN or out of int64's range raises."""
    low, high = -(2.0**63), 2.0**63

    def convert(x: Any, mask: Mask) -> Any:
        if isinstance(x, np.ndarray):
            bad = ~((x > low) & (x < high))
            if bad.any():
                if _needed(bad, mask):
                    raise ExprEvaluationError("int() of a double outside the int64 range (or NaN)", offset)
                x = np.where(bad, 0.0, x)
            return x.astype(np.int64)
        if not low < x < high:
            if _needed(True, mask):
                raise ExprEvaluationError("int() of a double outside the int64 range (or NaN)", offset)
            return 0
        return int(x)

    return convert


def _to_double(x: Any) -> Any:
    return x.astype(np.float64) if isinstance(x, np.ndarray) else float(x)


def _strings(x: Any) -> Any:
    return x.astype(str) if isinstance(x, np.ndarray) and x.dtype.kind == "O" else x


def _concat(a: Any, b: Any) -> Any:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.strings.add(_strings(a), _strings(b))
    return a + b


def _not(a: Any) -> Any:
    return ~a if isinstance(a, np.ndarray) else not a


def _length(mapping: Mapping[str, Any]) -> int:
    """M, the number of list elements: the length of any of its field arrays."""
    for values in mapping.values():
        return len(values)
    return 0


def _varies(p: Any, m: int) -> bool:
    """Whether a predicate's value has the innermost list's axis (last) rather than a constant."""
    return isinstance(p, np.ndarray) and p.ndim > 0 and p.shape[-1] == m


def _constant_part(p: Any) -> Any:
    return p[..., 0] if isinstance(p, np.ndarray) else p


def _exists(p: Any, m: int) -> Any:
    return _py(p.any(axis=-1)) if _varies(p, m) else _constant_part(p) & (m > 0)


def _all(p: Any, m: int) -> Any:
    return _py(p.all(axis=-1)) if _varies(p, m) else _constant_part(p) | (m == 0)


def _exists_one(p: Any, m: int) -> Any:
    return _py(np.count_nonzero(p, axis=-1) == 1) if _varies(p, m) else _constant_part(p) & (m == 1)


def _count(p: Any, m: int) -> Any:
    if _varies(p, m):
        return _py(np.count_nonzero(p, axis=-1).astype(np.int64))
    p = _constant_part(p)
    return p * m if isinstance(p, np.ndarray) else (m if p else 0)


_MACROS = {"exists": _exists, "all": _all, "exists_one": _exists_one, "filter": _count}


# ------------------------------------------------------------------------ compiler

_NOT_CONSTANT = object()


@dataclass(frozen=True)
class _Code:
    """A typed, compiled subexpression."""

    type: Type | str  # 'filter' for L.filter(v, p), valid only under size()
    run: Runner | None = None
    const: Any = _NOT_CONSTANT
    raises: bool = False  # whether it can raise, so callers pass it a row mask
    ref: tuple[Any, ...] = ()  # objects: ('global', name) or ('var', level, list); lists: (name,)
    reads: bool = False  # a bare name or field: the result must be copied, not aliased
    static: bool = False  # reads only names the caller declared static (see ``compile_vector``'s ``tabulate``)


@dataclass
class _Scope:
    types: Mapping[str, Type]
    variables: dict[str, tuple[int, str, Object]]  # macro variable -> (level, list name, element)
    depth: int
    names: set[str] = field(default_factory=set)
    fields: set[tuple[str, str]] = field(default_factory=set)
    sized: set[str] = field(default_factory=set)  # lists whose length M is read
    quiet: list[bool] = field(default_factory=lambda: [False])  # numpy may warn: silence it
    static: frozenset[tuple[str, str | None]] = frozenset()  # (name, field or None) the caller tabulates
    tabulate: Callable[[Runner], Runner] | None = None
    lists: tuple[str, ...] = ()  # the lists of the enclosing macros, outermost first
    terms: dict[tuple[str, ...], int] = field(default_factory=dict)  # subexpressions per enclosing lists (shared)


def _constant(value: Any, type_: ScalarType) -> _Code:
    return _Code(type_, lambda env, mask: value, const=value)


def _folded(code: _Code, parts: tuple[_Code, ...]) -> _Code:
    """The code, evaluated now when every part is constant (unless that raises: then at run time)."""
    if code.run is None or not all(p.const is not _NOT_CONSTANT for p in parts):
        return _marked(code, parts)
    try:
        return _constant(_py(code.run({}, None)), code.type)
    except ExprOverflowError as error:  # constants that overflow: no value of any environment can save them
        raise ExprError(error.message, error.offset) from None
    except ExprEvaluationError:
        return code


def _marked(code: _Code, parts: tuple[_Code, ...]) -> _Code:
    """The code, marked static when its parts are static or constant (and at least one is static)."""
    if not code.raises and any(p.static for p in parts) and all(p.static or p.const is not _NOT_CONSTANT for p in parts):
        return replace(code, static=True)
    return code


def _hoisted(scope: _Scope, *parts: _Code) -> tuple[_Code, ...]:
    """The parts of an operation, each static one replaced by its table when the operation itself is not static.

    A static part depends only on names that are fixed per robot cell (its cell, fixed
    entities' cells, ``N``, ``params``): ``scope.tabulate`` evaluates it once for every
    cell and returns a runner that looks the value up.
    """
    if scope.tabulate is None or all(p.static or p.const is not _NOT_CONSTANT for p in parts):
        return parts
    return tuple(_tabulated(p, scope) if p.static else p for p in parts)


def _tabulated(code: _Code, scope: _Scope) -> _Code:
    if code.reads:  # a bare read: a lookup would cost as much
        return code
    # reads: the lookup returns a row of the table, so a whole expression's value is copied, as for a bare read
    return _Code(code.type, scope.tabulate(code.run), raises=False, reads=True)  # type: ignore[misc]


def _compile(node: _Node, scope: _Scope) -> _Code:
    scope.terms[scope.lists] = scope.terms.get(scope.lists, 0) + 1  # one value per row and element of those lists
    if node.kind == "lit":
        return _constant(node.value, node.type)
    if node.kind == "name":
        return _name(node, scope)
    if node.kind == "member":
        return _member(node, scope)
    if node.kind == "call":
        return _call(node, scope)
    if node.kind == "unary":
        return _unary(node, scope)
    if node.kind == "cond":
        return _conditional(node, scope)
    return _binary(node, scope)


def _value(node: _Node, scope: _Scope) -> _Code:
    """A subexpression that must be a scalar value (not an object or a list)."""
    code = _compile(node, scope)
    if isinstance(code.type, ScalarType):
        return code
    if code.type == "filter":
        raise ExprError("filter(...) is supported only as filter(...).size()", _start(node))
    name = _describe(node)
    if isinstance(code.type, ListOf):
        raise ExprError(f"'{name}' is a list: use {name}.exists(v, ...), .all, .exists_one, "
                        f".filter(v, ...).size() or .size()", _start(node))
    raise ExprError(f"'{name}' is an object: use one of its fields", _start(node))


def _start(node: _Node) -> int:
    """Where a subexpression begins (a node's own offset is its operator or field name)."""
    if node.kind in ("member", "call") and node.target is not None:
        return _start(node.target)
    if node.kind in ("binary", "cond"):
        return _start(node.args[0])
    return node.offset


def _describe(node: _Node) -> str:
    if node.kind == "name":
        return node.value
    if node.kind == "member" and node.target is not None:
        return f"{_describe(node.target)}.{node.value}"
    return "this"


def _reader(name: str, key: str | None, shape: tuple[int, ...] | None) -> Runner:
    """Reads ``env[name]`` (or its field ``key``); arrays inside macros get trailing axes so that
    they broadcast by row. Written out per case: this runs once per name per evaluation."""
    if key is None and shape is None:
        def read(env: Env, mask: Mask) -> Any:
            value = env[name]
            return value if isinstance(value, np.ndarray) else _py(value)
    elif key is None:
        def read(env: Env, mask: Mask) -> Any:
            value = env[name]
            return value.reshape(shape) if isinstance(value, np.ndarray) else _py(value)
    elif shape is None:
        def read(env: Env, mask: Mask) -> Any:
            value = env[name][key]
            return value if isinstance(value, np.ndarray) else _py(value)
    else:
        def read(env: Env, mask: Mask) -> Any:
            value = env[name][key]
            return value.reshape(shape) if isinstance(value, np.ndarray) else _py(value)
    return read


def _row_shape(extra_axes: int) -> tuple[int, ...] | None:
    return (-1,) + (1,) * extra_axes if extra_axes else None


def _name(node: _Node, scope: _Scope) -> _Code:
    name = node.value
    if name in scope.variables:
        level, list_name, element = scope.variables[name]
        return _Code(element, ref=("var", level, list_name))
    type_ = scope.types.get(name)
    if type_ is None:
        known = sorted({*scope.types, *scope.variables})
        raise ExprError(f"unknown name '{name}' (known: {', '.join(known)}){_hint(name, known)}", node.offset)
    scope.names.add(name)
    if isinstance(type_, Object):
        return _Code(type_, ref=("global", name))
    if isinstance(type_, ListOf):
        return _Code(type_, ref=(name,))
    static = scope.depth == 0 and (name, None) in scope.static
    return _Code(type_, _reader(name, None, _row_shape(scope.depth)), reads=True, static=static)


def _hint(word: str, choices: list[str]) -> str:
    close = difflib.get_close_matches(word, choices, n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _member(node: _Node, scope: _Scope) -> _Code:
    target = _compile(node.target, scope)
    owner, key = _describe(node.target), node.value
    if not isinstance(target.type, Object):
        if isinstance(target.type, ListOf):
            raise ExprError(f"'{owner}' is a list: its fields are read through a macro variable, "
                            f"e.g. {owner}.exists(v, v.{key} ...)", node.offset)
        raise ExprError(f"'{owner}' is {_a(target.type)}: it has no fields", node.offset)
    known = sorted(target.type.fields)
    if key not in target.type.fields:
        hint = _hint(f"{owner}.{key}", [f"{owner}.{f}" for f in known])
        raise ExprError(f"unknown field '{owner}.{key}' (fields of {owner}: {', '.join(known)}){hint}", node.offset)
    type_ = target.type.fields[key]
    if target.ref[0] == "global":
        name = target.ref[1]
        scope.fields.add((name, key))
        static = scope.depth == 0 and (name, key) in scope.static
        return _Code(type_, _reader(name, key, _row_shape(scope.depth)), reads=True, static=static)
    _, level, list_name = target.ref
    scope.fields.add((list_name, key))
    return _Code(type_, _reader(list_name, key, _row_shape(scope.depth - level)), reads=True)


def _a(type_: Any) -> str:
    text = str(type_)
    return ("an " if text[0] in "aeiou" else "a ") + text


_FUNCTIONS = "supported functions: double(x), int(x), size(L)"
_METHODS = "supported on lists: L.exists(v, p), L.all(v, p), L.exists_one(v, p), L.filter(v, p).size(), L.size()"


def _call(node: _Node, scope: _Scope) -> _Code:
    if node.target is not None:
        return _method(node, scope)
    function, args = node.value, node.args
    if function not in ("double", "int", "size"):
        raise ExprError(f"function '{function}' is not supported ({_FUNCTIONS})", node.offset)
    if len(args) != 1:
        raise ExprError(f"{function}() takes one argument, got {len(args)}", node.offset)
    if function == "size":
        return _size(_compile(args[0], scope), args[0], scope)
    arg = _value(args[0], scope)
    if function == "double":
        if arg.type not in (INT, DOUBLE):
            raise ExprError(f"double() needs an int or a double, got {arg.type}", node.offset)
        if arg.type == DOUBLE:
            return arg
        run = arg.run
        return _folded(_Code(DOUBLE, lambda env, mask: _to_double(run(env, mask)), raises=arg.raises), (arg,))
    if arg.type == BOOL:
        raise ExprError("int() of a bool is not supported: write (b ? 1 : 0)", node.offset)
    if arg.type not in (INT, DOUBLE):
        raise ExprError(f"int() needs a double or an int, got {arg.type}", node.offset)
    if arg.type == INT:
        return arg
    run, convert = arg.run, _int_converter(node.offset)
    return _folded(_Code(INT, lambda env, mask: convert(run(env, mask), mask), raises=True), (arg,))


def _size(target: _Code, node: _Node, scope: _Scope) -> _Code:
    if target.type == "filter":
        return target.ref[0]
    if not isinstance(target.type, ListOf):
        raise ExprError(f"size() is supported only for lists, not {_a(target.type)}", node.offset)
    name = target.ref[0]
    scope.sized.add(name)
    return _Code(INT, lambda env, mask: _length(env[name]))


def _method(node: _Node, scope: _Scope) -> _Code:
    method, args = node.value, node.args
    if method == "size" and not args:
        return _size(_compile(node.target, scope), node.target, scope)
    if method not in _MACROS:
        raise ExprError(f"method '.{method}()' is not supported ({_METHODS})", node.offset)
    target = _compile(node.target, scope)
    if not isinstance(target.type, ListOf):
        raise ExprError(f"{method}() needs a list, but '{_describe(node.target)}' is {_a(target.type)}", node.offset)
    if len(args) != 2 or args[0].kind != "name":
        raise ExprError(f"{method}() takes a variable name and a predicate: {method}(v, ...)", node.offset)
    list_name, variable = target.ref[0], args[0].value
    inner = _Scope(scope.types, {**scope.variables, variable: (scope.depth + 1, list_name, target.type.element)},
                   scope.depth + 1, scope.names, scope.fields, scope.sized, scope.quiet,  # nothing static inside
                   lists=scope.lists + (list_name,), terms=scope.terms)
    pred = _value(args[1], inner)
    if pred.type != BOOL:
        raise ExprError(f"the predicate of {method}() must be a bool, got {pred.type}", _start(args[1]))
    scope.sized.add(list_name)
    reduce, test = _MACROS[method], pred.run
    if pred.raises:
        def run(env: Env, mask: Mask) -> Any:
            return reduce(test(env, None if mask is None else mask[..., None]), _length(env[list_name]))
    else:
        def run(env: Env, mask: Mask) -> Any:
            return reduce(test(env, None), _length(env[list_name]))
    code = _Code(INT if method == "filter" else BOOL, run, raises=pred.raises)
    if method != "filter":
        return code
    return _Code("filter", ref=(code,))  # size() of it gives the count


def _unary(node: _Node, scope: _Scope) -> _Code:
    arg = _value(node.args[0], scope)
    run = arg.run
    if node.value == "!":
        if arg.type != BOOL:
            raise ExprError(f"'!' needs a bool operand, got {arg.type}", node.offset)
        code = _Code(BOOL, lambda env, mask: _not(run(env, mask)), raises=arg.raises)
    else:
        if arg.type not in (INT, DOUBLE):
            raise ExprError(f"'-' needs an int or a double operand, got {arg.type}", node.offset)
        negate = _int_negator(node.offset) if arg.type == INT else operator.neg
        code = _Code(arg.type, lambda env, mask: negate(run(env, mask)), raises=arg.raises)
    return _folded(code, (arg,))


_ARITHMETIC = {
    ("+", DOUBLE): operator.add, ("-", DOUBLE): operator.sub, ("*", DOUBLE): operator.mul,
    ("/", DOUBLE): _double_div, ("+", STRING): _concat,
}
_RELATIONS = {"==": operator.eq, "!=": operator.ne, "<": operator.lt, "<=": operator.le,
              ">": operator.gt, ">=": operator.ge}


def _binary(node: _Node, scope: _Scope) -> _Code:
    op = node.value
    left, right = _value(node.args[0], scope), _value(node.args[1], scope)
    left, right = _hoisted(scope, left, right)
    if op in ("&&", "||"):
        for side in (left, right):
            if side.type != BOOL:
                raise ExprError(f"'{op}' needs bool operands, got {side.type}", node.offset)
        return _logic(op, left, right)
    if left.type != right.type:
        if {left.type, right.type} == {INT, DOUBLE}:
            raise ExprError(f"'{op}' on int and double: CEL never mixes int and double: write 1.0, or double(x)", node.offset)
        raise ExprError(f"'{op}' needs operands of the same type, got {left.type} and {right.type}", node.offset)
    raises = left.raises or right.raises
    if left.type in (INT, DOUBLE) and op in "+-*/%" and (left.type == DOUBLE or op == "/"):
        scope.quiet[0] = True  # double overflow, x / 0.0 and int64 MIN / -1 make numpy warn
    if op in _RELATIONS:
        return _folded(_Code(BOOL, _apply(_RELATIONS[op], left, right), raises=raises), (left, right))
    if op in ("/", "%") and left.type == INT:
        divide, lr, rr = _int_divider(node.offset, op == "%"), left.run, right.run
        code = _Code(INT, lambda env, mask: divide(lr(env, mask), rr(env, mask), mask), raises=True)
        return _folded(code, (left, right))
    function = _int_arithmetic(op, node.offset) if left.type == INT and op in _EXACT else _ARITHMETIC.get((op, left.type))
    if function is None:
        hint = " (% is for ints only)" if op == "%" else ""
        raise ExprError(f"'{op}' is not defined for {left.type} operands{hint}", node.offset)
    return _folded(_Code(left.type, _apply(function, left, right), raises=raises), (left, right))


def _apply(function: Callable[[Any, Any], Any], left: _Code, right: _Code) -> Runner:
    """``function(left, right)``, with constant operands bound now rather than called for."""
    lr, rr = left.run, right.run
    if right.const is not _NOT_CONSTANT:
        b = right.const
        return lambda env, mask: function(lr(env, mask), b)
    if left.const is not _NOT_CONSTANT:
        a = left.const
        return lambda env, mask: function(a, rr(env, mask))
    return lambda env, mask: function(lr(env, mask), rr(env, mask))


def _narrowed(mask: Mask, rows: Any) -> Any:
    return rows if mask is None else mask & rows


def _logic(op: str, left: _Code, right: _Code) -> _Code:
    """``&&`` / ``||``: the right side is evaluated for the rows the left side leaves open."""
    is_and = op == "&&"
    if left.const is not _NOT_CONSTANT:  # true && x is x; false && x is false
        return right if bool(left.const) == is_and else _constant(not is_and, BOOL)
    if right.const is not _NOT_CONSTANT:  # x && true is x; CEL: x && false is false, even for an error x
        return left if bool(right.const) == is_and else _constant(not is_and, BOOL)
    lr, rr = left.run, right.run
    if is_and:
        if right.raises:
            def run(env: Env, mask: Mask) -> Any:
                a = lr(env, mask)
                if isinstance(a, np.ndarray):
                    return a & rr(env, _narrowed(mask, a))
                return rr(env, mask) if a else False
        else:
            def run(env: Env, mask: Mask) -> Any:
                a = lr(env, mask)
                if isinstance(a, np.ndarray):
                    return a & rr(env, None)
                return rr(env, None) if a else False
    else:
        if right.raises:
            def run(env: Env, mask: Mask) -> Any:
                a = lr(env, mask)
                if isinstance(a, np.ndarray):
                    return a | rr(env, _narrowed(mask, ~a))
                return True if a else rr(env, mask)
        else:
            def run(env: Env, mask: Mask) -> Any:
                a = lr(env, mask)
                if isinstance(a, np.ndarray):
                    return a | rr(env, None)
                return True if a else rr(env, None)
    return _marked(_Code(BOOL, run, raises=left.raises or right.raises), (left, right))


def _conditional(node: _Node, scope: _Scope) -> _Code:
    cond, then, other = _hoisted(scope, *(_value(arg, scope) for arg in node.args))
    if cond.type != BOOL:
        raise ExprError(f"the condition of '? :' must be a bool, got {cond.type}", _start(node.args[0]))
    if then.type != other.type:
        mix = " (CEL never mixes int and double: write 1.0, or double(x))" if {then.type, other.type} == {INT, DOUBLE} else ""
        raise ExprError(f"the branches of '? :' must have the same type, got {then.type} and {other.type}{mix}", node.offset)
    if cond.const is not _NOT_CONSTANT:
        return then if cond.const else other
    cr, tr, orun = cond.run, then.run, other.run
    guard_then, guard_other = then.raises, other.raises

    def run(env: Env, mask: Mask) -> Any:
        c = cr(env, mask)
        if not isinstance(c, np.ndarray):
            return tr(env, mask) if c else orun(env, mask)
        a = tr(env, _narrowed(mask, c) if guard_then else None)
        b = orun(env, _narrowed(mask, ~c) if guard_other else None)
        return np.where(c, a, b)

    return _marked(_Code(then.type, run, raises=cond.raises or then.raises or other.raises), (cond, then, other))


# ------------------------------------------------------------------------- public

_DTYPES = {BOOL: np.bool_, INT: np.int64, DOUBLE: np.float64, STRING: np.str_}
_PYTHON = {BOOL: bool, INT: int, DOUBLE: float, STRING: str}


@dataclass(frozen=True, eq=False)
class VectorExpression:
    """A compiled expression: call it with an environment to get its value for every row."""

    source: str
    names: frozenset[str]
    fields: frozenset[tuple[str, str]]
    type: ScalarType
    _run: Runner = field(repr=False)
    _quiet: bool = field(repr=False)  # needs numpy's floating-point warnings silenced
    _copy: bool = field(repr=False)  # a bare read: copy, so the result does not alias the input
    constant: bool = False  # its value depends on no name: the same for every environment
    cost_terms: tuple[tuple[tuple[str, ...], int], ...] = ()  # (enclosing macros' lists, subexpressions) pairs

    def cost(self, sizes: Mapping[str, int], rows: int = 1) -> int:
        """About how many values one evaluation computes: for each subexpression, ``rows`` times the
        sizes of the lists of the macros around it (``sizes``: list name -> its length)."""
        total = 0
        for lists, count in self.cost_terms:
            values = rows * count
            for name in lists:
                values *= max(1, int(sizes.get(name, 1)))
            total += values
        return total

    def __post_init__(self) -> None:  # the result's numpy and Python types, looked up once (an Enum hashes in Python)
        object.__setattr__(self, "_dtype", np.dtype(_DTYPES[self.type]))
        object.__setattr__(self, "_cast", _PYTHON[self.type])

    def __call__(self, env: Env, rows: int | None = None) -> Any:
        """The value: shape [rows] when a row-valued input is used or ``rows`` is given, else a Python scalar.

        Raises ExprEvaluationError for an int division or modulo by zero (or ``int()`` of an
        out-of-range double) at a row whose value is needed.
        """
        if self._quiet:
            with np.errstate(all="ignore"):
                value = self._run(env, None)
        else:
            value = self._run(env, None)
        dtype = self._dtype  # type: ignore[attr-defined]
        if isinstance(value, np.ndarray):
            if self.type is STRING:
                value = value.astype(str) if value.dtype.kind != "U" else value
            elif value.dtype != dtype:
                value = value.astype(dtype)
            elif self._copy:
                value = value.copy()
            if rows is not None and value.shape != (rows,):
                value = np.broadcast_to(value, (rows,)).copy()
            return value
        value = self._cast(value)  # type: ignore[attr-defined]
        if rows is None:
            return value
        return np.full(rows, value) if self.type is STRING else np.full(rows, value, dtype=dtype)


def check_nesting(source: str) -> None:
    """Raise ExprTooDeep when ``source`` nests deeper than MAX_NESTING or MAX_HEIGHT; other faults
    are left to the compilers (``cel`` and ``compile_vector``), which report them in their words."""
    try:
        _Parser(source).parse()
    except ExprTooDeep:
        raise
    except ExprError:
        pass


def compile_vector(source: str, types: Mapping[str, Type], static: Iterable[tuple[str, str | None]] = (),
                   tabulate: Callable[[Runner], Runner] | None = None) -> VectorExpression:
    """Parse, type-check and compile ``source``; ``types`` gives each name's type.

    With ``tabulate``, every largest subexpression that reads only ``static`` names
    (``(name, field)``, or ``(name, None)`` for a plain value) and cannot raise is handed
    to it once, at compile time, as a runner; the runner it returns replaces it. A
    simulator passes its robot's cell and fixed entity cells as static and returns a
    lookup into a table over all cells, so that ``robot.x == self.x && self.wants`` costs
    one lookup and one ``&`` per step.

    Raises ExprError (with the offset of the problem) for syntax errors, constructs outside
    the subset, unknown names or fields, and type errors.
    """
    for name, type_ in types.items():
        if not isinstance(type_, (ScalarType, Object, ListOf)):
            raise TypeError(f"the type of {name!r} must be BOOL, INT, DOUBLE, STRING, an Object or a ListOf, not {type_!r}")
    tree = _Parser(source).parse()
    scope = _Scope(types, {}, 0, static=frozenset(static) if tabulate else frozenset(), tabulate=tabulate)
    code = _value(tree, scope)
    if code.static:
        code = _tabulated(code, scope)
    for name in scope.sized:  # the caller must pass one field of a sized list, for its length
        element = types[name].element  # type: ignore[union-attr]
        if element.fields and not any(n == name for n, _ in scope.fields):
            scope.fields.add((name, min(element.fields)))
    return VectorExpression(
        source=source,
        names=frozenset(scope.names),
        fields=frozenset(scope.fields),
        type=code.type,  # type: ignore[arg-type]
        _run=code.run,  # type: ignore[arg-type]
        _quiet=scope.quiet[0],
        _copy=code.reads,
        constant=code.const is not _NOT_CONSTANT,
        cost_terms=tuple(scope.terms.items()),
    )

