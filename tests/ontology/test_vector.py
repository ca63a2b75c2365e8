"""The vectorised CEL subset: row by row it must agree with the ``cel`` package (the reference)."""
from __future__ import annotations

import math
from typing import Any

import cel
import numpy as np
import pytest

from normsim.ontology.vector import (
    BOOL, DOUBLE, INT, STRING, ExprError, ExprEvaluationError, ListOf, Object, compile_vector,
)

ROBOT = Object({"x": INT, "y": INT, "at_goal": BOOL})
SELF = Object({"x": INT, "y": INT, "index": INT, "n": INT, "wants": BOOL, "served": BOOL,
               "distance": DOUBLE, "name": STRING})
ITEM = Object({"x": INT, "y": INT, "wants": BOOL, "w": DOUBLE, "kind": STRING})
TYPES = {"robot": ROBOT, "self": SELF, "t": INT, "action": STRING, "a": ListOf(ITEM)}
WORDS = np.array(["go", "stay", "wait", ""])


def random_env(rng: np.random.Generator, rows: int, items: int) -> dict[str, Any]:
    """Small ints (zeros and negatives included) so that divisions hit their edge cases."""
    def ints(n: int) -> np.ndarray:
        return rng.integers(-3, 4, n).astype(np.int64)

    def doubles(n: int) -> np.ndarray:
        return rng.choice([-2.5, -1.0, 0.0, 0.5, 1.0, 3.25], n)

    return {
        "robot": {"x": int(rng.integers(-3, 4)), "y": int(rng.integers(-3, 4)), "at_goal": bool(rng.random() < 0.5)},
        "self": {"x": ints(rows), "y": ints(rows), "index": np.arange(rows, dtype=np.int64), "n": ints(rows),
                 "wants": rng.random(rows) < 0.5, "served": rng.random(rows) < 0.5,
                 "distance": doubles(rows), "name": rng.choice(WORDS, rows)},
        "t": int(rng.integers(0, 5)),
        "action": rng.choice(WORDS, rows),
        "a": {"x": ints(items), "y": ints(items), "wants": rng.random(items) < 0.5, "w": doubles(items),
              "kind": rng.choice(WORDS, items).astype(object)},  # strings may come as object arrays too
    }


def row_env(env: dict[str, Any], i: int) -> dict[str, Any]:
    """Row i as plain Python values, as the cel package takes them."""
    def plain(v: Any) -> Any:
        return v[i].item() if isinstance(v, np.ndarray) and isinstance(v[i], np.generic) else (
            v[i] if isinstance(v, np.ndarray) else v)

    items = env["a"]
    count = len(items["x"])
    return {
        "robot": dict(env["robot"]),
        "self": {k: plain(v) for k, v in env["self"].items()},
        "t": env["t"],
        "action": plain(env["action"]),
        "a": [{k: (v[j].item() if isinstance(v[j], np.generic) else v[j]) for k, v in items.items()}
              for j in range(count)],
    }


def one_row(env: dict[str, Any], i: int) -> dict[str, Any]:
    """The env restricted to row i (arrays of length 1), for the vectorised evaluator."""
    return {
        **env,
        "self": {k: v[i:i + 1] for k, v in env["self"].items()},
        "action": env["action"][i:i + 1],
    }


def reference(program: Any, env: dict[str, Any]) -> tuple[bool | None, Any]:
    """(True, value), (False, None) where cel raises, or (None, None) where cel cannot say.

    The cel package raises TypeError ("no such overload") for ``<`` and friends on a NaN,
    where CEL's specification (and this evaluator, and IEEE) gives false; an expression that
    compiled here is well typed, so a TypeError can only be that.
    """
    try:
        return True, program.execute(env)
    except TypeError:
        return None, None
    except Exception:  # the CEL core raises ZeroDivisionError, OverflowError, ...
        return False, None


def same(mine: Any, theirs: Any) -> bool:
    if isinstance(theirs, float):
        return isinstance(mine, float) and (mine == theirs or (math.isnan(mine) and math.isnan(theirs)))
    return type(mine) is type(theirs) and mine == theirs


def python(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value


ABSORBING = ("&&", "||", ".exists(", ".all(")


def check_against_cel(source: str, env: dict[str, Any], rows: int) -> None:
    """Every row of the vectorised value equals cel's value for that row (or both raise)."""
    expr = compile_vector(source, TYPES)
    program = cel.compile(source)
    try:
        whole = expr(env, rows=rows)
    except ExprEvaluationError:
        whole = None
    assert whole is None or (isinstance(whole, np.ndarray) and whole.shape == (rows,))
    for i in range(rows):
        ok, theirs = reference(program, row_env(env, i))
        if ok is None:
            continue
        try:
            mine = python(expr(one_row(env, i), rows=1)[0])
        except ExprEvaluationError:
            # A documented difference: CEL lets && / || / exists / all absorb an error on one side.
            assert not ok or any(op in source for op in ABSORBING), (source, i, theirs)
            continue
        assert ok, (source, i, "cel raised but the vectorised evaluator did not", mine)
        assert same(mine, theirs), (source, i, mine, theirs)
        if whole is not None:
            assert same(python(whole[i]), theirs), (source, i, whole[i], theirs)


EXPRESSIONS = [
    "robot.x == self.x && robot.y == self.y && self.wants",
    "self.wants || robot.at_goal",
    "!self.served && (self.x > 0 || self.y <= -1)",
    "self.x + self.y * 2 - t",
    "self.x - -3",
    "-self.x * robot.y",
    "self.n / 2",
    "self.x / -2",
    "-7 / 2 + self.x % 3",
    "self.x % -2",
    "self.n != 0 ? self.x / self.n : 0",
    "self.n != 0 ? self.x % self.n : -1",
    "self.n == 0 || self.x / self.n > 0",
    "self.n != 0 && self.x % self.n == 0",
    "self.n > 0 ? (self.x > 0 ? 1 : 2) : (self.y > 0 ? 3 : 4)",
    "self.x > 0 ? self.wants : self.served",
    "self.distance * 2.0 + 0.5",
    "self.distance / 0.0",
    "self.distance / double(self.n)",
    "double(self.x) / 4.0 < self.distance",
    "int(self.distance * 3.0)",
    "int(-2.7) + int(self.distance)",
    "double(t) + 1e-9 > 0.0",
    "self.distance == 0.5 || self.distance != -1.0",
    "action == 'go'",
    "action == \"stay\" && self.wants",
    "action != 'wait' ? action : 'idle'",
    "action + '!' == 'go!'",
    "self.name < action",
    "self.name >= 'stay'",
    "self.name + '-' + action",
    "a.exists(v, v.wants)",
    "a.all(v, v.x >= -3)",
    "a.all(v, v.wants)",
    "a.exists_one(v, v.x == self.x)",
    "a.exists(v, v.x == self.x && v.y == self.y)",
    "a.exists(v, v.wants && v.x != self.index)",
    "a.filter(v, v.wants).size()",
    "a.filter(v, v.x > self.x).size() + 1",
    "size(a)",
    "a.size() - t",
    "size(a.filter(v, v.kind == action))",
    "a.exists(v, a.exists(w, v.x == w.y && w.x != self.y))",
    "a.all(v, a.exists(w, w.x >= v.x))",
    "a.exists(v, a.filter(w, w.x == v.x).size() > 1)",
    "a.exists(v, self.wants)",
    "a.all(v, self.served)",
    "a.exists_one(v, robot.at_goal)",
    "a.filter(v, self.wants).size()",
    "a.exists(v, v.w > self.distance)",
    "a.exists(v, v.x != 0 && self.x / v.x > 0)",
    "a.all(v, v.x == 0 || self.n % v.x == 0)",
    "a.exists(v, v.kind == 'go') ? 1 : 0",
    "self['wants'] && robot['x'] > 0",
    "1 + 2 * 3 == 7 && !(2 < 1)",
    "(self.x > 0) == (self.y > 0)",
    "self.wants != robot.at_goal",
    "true ? self.x : 0",
    "t > 2 ? self.distance : -1.5",
    "robot.x * robot.y - t % 3",
    "0x10 + self.x",
    "self.x < self.y == true",
    "self.n != 0 ? 10 / self.n : 0",
]


@pytest.mark.parametrize("source", EXPRESSIONS)
def test_matches_cel_row_by_row(source: str) -> None:
    for seed in range(4):
        rng = np.random.default_rng(seed)
        for rows in (0, 1, 5):
            env = random_env(rng, rows, items=int(rng.integers(0, 4)))
            check_against_cel(source, env, rows)


def test_scalar_env_gives_python_scalars() -> None:
    env = {"robot": {"x": 3, "y": 4, "at_goal": False}, "t": 7}
    assert compile_vector("robot.x * t - robot.y", TYPES)(env) == 17
    value = compile_vector("robot.x == 3 && !robot.at_goal", TYPES)(env)
    assert value is True
    assert compile_vector("double(t) / 2.0", TYPES)(env) == 3.5


def test_numpy_scalars_in_env() -> None:
    env = {"robot": {"x": np.int64(3), "y": np.int64(4), "at_goal": np.bool_(True)}, "t": np.int64(2)}
    assert compile_vector("robot.x / t + robot.y", TYPES)(env) == 5
    assert compile_vector("robot.at_goal", TYPES)(env) is True


def test_short_circuit_mask_guards_division() -> None:
    env = {"self": {"n": np.array([0, 2, -5, 0])}}
    guarded = compile_vector("self.n != 0 ? 10 / self.n : 0", TYPES)
    assert guarded(env).tolist() == [0, 5, -2, 0]
    assert compile_vector("self.n != 0 && 10 % self.n == 0", TYPES)(env).tolist() == [False, True, True, False]
    assert compile_vector("self.n == 0 || 10 / self.n > 3", TYPES)(env).tolist() == [True, True, False, True]
    with pytest.raises(ExprEvaluationError) as raised:
        compile_vector("10 / self.n > 1", TYPES)(env)
    assert raised.value.offset == 3
    with pytest.raises(ExprEvaluationError) as raised:
        compile_vector("self.n > -9 ? 10 % self.n : 0", TYPES)(env)
    assert raised.value.offset == 17


def test_scalar_division_by_zero_only_where_needed() -> None:
    env = {"self": {"wants": np.array([False, False])}, "t": 0}
    assert compile_vector("self.wants && 1 / t == 1", TYPES)(env).tolist() == [False, False]
    with pytest.raises(ExprEvaluationError):
        compile_vector("1 / t == 1", TYPES)(env)
    with pytest.raises(ExprEvaluationError):  # a constant division by zero is kept for run time
        compile_vector("1 % 0", TYPES)({})
    assert compile_vector("false && 1 / 0 == 1", TYPES)({}) is False


def test_division_inside_macro_masked_by_element() -> None:
    types = {"self": SELF, "a": ListOf(ITEM)}
    env = {"self": {"x": np.array([6, 7])}, "a": {"x": np.array([0, 2, 3])}}
    assert compile_vector("a.filter(v, v.x != 0 && self.x % v.x == 0).size()", types)(env).tolist() == [2, 0]
    with pytest.raises(ExprEvaluationError):
        compile_vector("a.exists(v, self.x % v.x == 0)", types)(env)


def test_broadcasting_and_empty_lists() -> None:
    assert compile_vector("1 + 2", TYPES)({}, rows=5).tolist() == [3] * 5
    assert compile_vector("t > 1", TYPES)({"t": 3}, rows=2).dtype == np.bool_
    empty = {"a": {"x": np.zeros(0, np.int64), "wants": np.zeros(0, bool)}, "self": {"x": np.arange(3)}}
    assert compile_vector("a.exists(v, v.wants)", TYPES)(empty) is False
    assert compile_vector("a.all(v, v.wants)", TYPES)(empty) is True
    assert compile_vector("a.exists(v, v.x == self.x)", TYPES)(empty).tolist() == [False] * 3
    assert compile_vector("a.all(v, v.x == self.x)", TYPES)(empty).tolist() == [True] * 3
    assert compile_vector("size(a) + a.filter(v, v.wants).size()", TYPES)(empty, rows=2).tolist() == [0, 0]
    none = compile_vector("self.x + 1", TYPES)({"self": {"x": np.zeros(0, np.int64)}})
    assert none.shape == (0,) and none.dtype == np.int64


def test_result_dtypes_and_no_aliasing() -> None:
    env = {"self": {"x": np.arange(3), "name": np.array(["a", "b", "c"], dtype=object)}, "action": "go"}
    names = compile_vector("self.name", TYPES)(env)
    assert names.dtype.kind == "U" and names.tolist() == ["a", "b", "c"]
    xs = compile_vector("self.x", TYPES)(env)
    xs[0] = 99
    assert env["self"]["x"][0] == 0
    assert compile_vector("self.x > 0 ? action : 'no'", TYPES)(env).tolist() == ["no", "go", "go"]


def test_names_fields_type() -> None:
    expr = compile_vector("a.exists(g, g.wants && g.x != self.index) && t > 0", TYPES)
    assert expr.names == frozenset({"a", "self", "t"})
    assert expr.fields == frozenset({("a", "wants"), ("a", "x"), ("self", "index")})
    assert expr.type is BOOL and str(expr.type) == "bool"
    assert expr.source.startswith("a.exists")
    sized = compile_vector("size(a)", TYPES)  # one field of a sized list, so that its length is known
    assert len([f for f in sized.fields if f[0] == "a"]) == 1
    assert [str(t) for t in (BOOL, INT, DOUBLE, STRING)] == ["bool", "int", "double", "string"]


def compile_error(source: str) -> ExprError:
    with pytest.raises(ExprError) as raised:
        compile_vector(source, TYPES)
    assert not isinstance(raised.value, ExprEvaluationError)
    return raised.value


@pytest.mark.parametrize(("source", "offset", "words"), [
    ("slef.x > 0", 0, ["unknown name 'slef'", "did you mean 'self'"]),
    ("self.wnats", 5, ["unknown field 'self.wnats'", "fields of self:", "did you mean 'self.wants'"]),
    ("self['wnats']", 5, ["unknown field 'self.wnats'", "did you mean 'self.wants'"]),
    ("a.exists(v, v.wnats)", 14, ["unknown field 'v.wnats'", "did you mean 'v.wants'"]),
    ("self.x + 1.0", 7, ["CEL never mixes int and double: write 1.0, or double(x)"]),
    ("self.x == 1.0", 7, ["never mixes int and double"]),
    ("self.x && true", 7, ["'&&' needs bool operands, got int"]),
    ("self.wants ? 1 : 'no'", 11, ["branches", "same type", "int and string"]),
    ("self.x ? 1 : 2", 0, ["condition", "bool", "int"]),
    ("[1, 2]", 0, ["list literals are not supported", "supported:"]),
    ("{'a': 1}", 0, ["map literals are not supported"]),
    ("action in a", 7, ["'in' is not supported"]),
    ("max(1, 2)", 0, ["function 'max' is not supported"]),
    ("a.map(v, v.x)", 2, ["'.map()' is not supported"]),
    ("a.filter(v, v.wants)", 0, ["only as filter(...).size()"]),
    ("self == robot", 0, ["object"]),
    ("a", 0, ["'a' is a list"]),
    ("1u + 2", 0, ["uint literals"]),
    ("b'x'", 0, ["bytes literals"]),
    ("null", 0, ["null is not supported"]),
    (".5 + 1.0", 0, ["write 0.5"]),
    ("self.x % 2.0", 7, ["int and double"]),
    ("self.distance % 2.0", 14, ["'%' is not defined for double"]),
    ("int(self.wants)", 0, ["int() of a bool"]),
    ("!self.x", 0, ["'!' needs a bool"]),
    ("t.x", 2, ["'t' is an int: it has no fields"]),
    ("(self.x + 1", 11, ["expected ')'"]),
    ("self.x > ", 9, ["expected a value"]),
    ("self.x = 1", 7, ["write '=='"]),
    ("self.x & 1", 7, ["write '&&'"]),
    ("'abc", 0, ["unterminated string"]),
    ("self.x 1", 7, ["unexpected '1'"]),
    ("9223372036854775808", 0, ["out of the int64 range"]),
    ("a.exists(v)", 2, ["takes a variable name and a predicate"]),
    ("a.exists(v, v.x)", 12, ["predicate", "bool"]),
    ("self['x' + 'y']", 5, ["string literal key"]),
])
def test_compile_errors(source: str, offset: int, words: list[str]) -> None:
    error = compile_error(source)
    for word in words:
        assert word in error.message, (source, error.message)
    assert error.offset == offset, (source, error.offset, error.message)
    assert "\n" not in error.message


def test_literals() -> None:
    assert compile_vector("-9223372036854775808 < 0", TYPES)({}) is True
    assert compile_vector("'a\\n\\x41\\u00e9\\101' + \"\\\"\"", TYPES)({}) == 'a\nAéA"'
    assert compile_vector("r'a\\n'", TYPES)({}) == "a\\n"
    assert compile_vector("1e-9 > 0.0 && 2.5e3 == 2500.0", TYPES)({}) is True


def test_overflow_is_an_error() -> None:
    """CEL's ints are 64-bit and overflow is an error (issue 24: it used to wrap around)."""
    big = compile_vector("t * 9223372036854775807 + t", TYPES)
    for env in ({"t": 2}, {"t": np.array([2])}):
        with pytest.raises(ExprEvaluationError, match="overflow"):
            big(env)
    assert big({"t": 0}) == 0 and big({"t": -1}) == -9223372036854775808
    assert compile_vector("t * 3 - 1", TYPES)({"t": np.array([2, -2])}).tolist() == [5, -7]
    with pytest.raises(ExprError, match="overflow"):  # constants: at compile time
        compile_vector("-9223372036854775808 / -1", TYPES)
    with pytest.raises(ExprEvaluationError):
        compile_vector("int(1e30)", TYPES)({})


EDGES = [-2**63, -2**63 + 1, -2**62 - 1, -2**62, -3, -1, 0, 1, 2, 2**62 - 1, 2**62, 2**63 - 2, 2**63 - 1]


@pytest.mark.parametrize("op", ["+", "-", "*"])
def test_overflow_found_on_every_row_and_nowhere_else(op: str) -> None:
    """The fast range test in front of the exact one (issue 22's speed) misses no overflow and invents
    none: every pair of edge values, as array op array, array op scalar and scalar op array."""
    exact = {"+": lambda a, b: a + b, "-": lambda a, b: a - b, "*": lambda a, b: a * b}[op]
    run = compile_vector(f"p {op} q", {"p": INT, "q": INT})
    for x in EDGES:
        for y in EDGES:
            for a, b, pairs in ((np.array([x, 0]), np.array([y, 3]), [(x, y), (0, 3)]),
                                (np.array([x, -1]), y, [(x, y), (-1, y)]),
                                (x, np.array([y, 5]), [(x, y), (x, 5)])):
                want = [exact(p, q) for p, q in pairs]
                if all(-2**63 <= w < 2**63 for w in want):
                    assert run({"p": a, "q": b}).tolist() == want, (x, op, y)
                else:
                    with pytest.raises(ExprEvaluationError, match="overflow"):
                        run({"p": a, "q": b})


# ------------------------------------------------- parts fixed per robot cell, tabulated

CELLS = np.array([(x, y) for x in range(-2, 3) for y in range(-2, 3)], dtype=np.int64)  # the robot's cells
STATIC = [("robot", "x"), ("robot", "y"), ("robot", "at_goal"), ("self", "x"), ("self", "y"), ("self", "index")]


def tabulating(places: np.ndarray, calls: list[Any]) -> Any:
    """A ``tabulate`` as a simulator writes one: each part over every robot cell and entity, then a lookup by ``@cell``."""
    names = {"robot": {"x": CELLS[:, :1], "y": CELLS[:, 1:], "at_goal": (CELLS[:, :1] == 2)},
             "self": {"x": places[None, :, 0], "y": places[None, :, 1], "index": np.arange(len(places))[None]}}

    def tabulate(run: Any) -> Any:
        calls.append(run)
        table = np.ascontiguousarray(np.broadcast_to(run(names, None), (len(CELLS), len(places))))
        return lambda env, mask: table[env["@cell"]]
    return tabulate


def check_tabulated(source: str, seed: int) -> None:
    """With its fixed parts tabulated, an expression gives what it gives without, raising included."""
    rng = np.random.default_rng(seed)
    env = random_env(rng, 5, items=int(rng.integers(0, 4)))
    places = np.stack([env["self"]["x"], env["self"]["y"]], axis=1)
    cell = int(rng.integers(len(CELLS)))
    env["robot"] = {"x": int(CELLS[cell, 0]), "y": int(CELLS[cell, 1]), "at_goal": bool(CELLS[cell, 0] == 2)}
    plain = compile_vector(source, TYPES)
    tabulated = compile_vector(source, TYPES, STATIC, tabulating(places, []))
    outcomes = []
    for expr, names in ((plain, env), (tabulated, {**env, "@cell": cell})):
        try:
            outcomes.append(expr(names, rows=5).tolist())
        except ExprEvaluationError:
            outcomes.append("raises")
    assert outcomes[0] == outcomes[1] or all(map(_same_or_nan, outcomes[0], outcomes[1])), (source, outcomes)


def _same_or_nan(a: Any, b: Any) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


@pytest.mark.parametrize("source", EXPRESSIONS)
def test_tabulated_parts_give_the_same_values(source: str) -> None:
    for seed in range(6):
        check_tabulated(source, seed)


def test_only_the_largest_fixed_parts_are_tabulated() -> None:
    places = np.array([[0, 0], [1, -1], [2, 2]])

    def parts(source: str) -> int:
        calls: list[Any] = []
        compile_vector(source, TYPES, STATIC, tabulating(places, calls))
        return len(calls)

    assert parts("robot.x == self.x && robot.y == self.y && self.wants") == 1  # one table for both comparisons
    assert parts("robot.x == self.x && robot.y == self.y") == 1  # the whole expression
    assert parts("self.wants && !self.served") == 0  # nothing fixed
    assert parts("self.x") == 0  # a bare read gains nothing from a lookup
    assert parts("a.exists(v, v.x == robot.x + 1)") == 0  # inside a macro: per element, never tabulated
    assert parts("self.n != 0 ? robot.x * self.n : robot.y * 2") == 1  # robot.y * 2; robot.x * self.n reads self.n
    assert parts("self.wants ? robot.y / 2 : 0") == 0  # an int division may raise: evaluated where needed
    assert parts("robot.x > 0 && a.exists(v, v.wants)") == 1
    assert compile_vector("self.wants", TYPES).constant is False and compile_vector("1 + 2", TYPES).constant is True


# ------------------------------------------------------------ property test (hypothesis)

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

LEAVES = {
    "int": ["self.x", "self.y", "self.n", "self.index", "robot.x", "t", "size(a)", "0", "1", "-2", "3", "-7"],
    "double": ["self.distance", "0.5", "-2.0", "0.0", "1e-3"],
    "bool": ["self.wants", "self.served", "robot.at_goal", "true", "false"],
    "string": ["action", "self.name", "'go'", "'stay'", "''"],
}
VARIABLE_FIELDS = {"int": ["x", "y"], "double": ["w"], "bool": ["wants"], "string": ["kind"]}


@st.composite
def expressions(draw: Any, kind: str, depth: int, variables: tuple[str, ...] = ()) -> str:
    """A random well-typed expression of ``kind`` (CEL's strict typing: no int/double mixing)."""
    leaves = LEAVES[kind] + [f"{v}.{f}" for v in variables for f in VARIABLE_FIELDS[kind]]
    if depth == 0 or draw(st.integers(0, 3)) == 0:
        return draw(st.sampled_from(leaves))
    sub = lambda k: expressions(k, depth - 1, variables)  # noqa: E731
    choice = draw(st.integers(0, 5))
    if choice == 0:
        return f"({draw(sub('bool'))} ? {draw(sub(kind))} : {draw(sub(kind))})"
    if kind == "int":
        if choice == 1 and len(variables) < 2:
            v = f"v{len(variables)}"
            return f"a.filter({v}, {draw(expressions('bool', depth - 1, (*variables, v)))}).size()"
        if choice == 2:
            return f"int({draw(sub('double'))})"
        op = draw(st.sampled_from(["+", "-", "*", "/", "%"]))
        return f"({draw(sub('int'))} {op} {draw(sub('int'))})"
    if kind == "double":
        if choice == 1:
            return f"double({draw(sub('int'))})"
        op = draw(st.sampled_from(["+", "-", "*", "/"]))
        return f"({draw(sub('double'))} {op} {draw(sub('double'))})"
    if kind == "string":
        return f"({draw(sub('string'))} + {draw(sub('string'))})"
    if choice == 1 and len(variables) < 2:
        v = f"v{len(variables)}"
        macro = draw(st.sampled_from(["exists", "all", "exists_one"]))
        return f"a.{macro}({v}, {draw(expressions('bool', depth - 1, (*variables, v)))})"
    if choice == 2:
        return f"!{draw(sub('bool'))}"
    if choice == 3:
        return f"({draw(sub('bool'))} {draw(st.sampled_from(['&&', '||']))} {draw(sub('bool'))})"
    operand = draw(st.sampled_from(["int", "double", "string", "bool"]))
    op = draw(st.sampled_from(["==", "!=", "<", "<=", ">", ">="]))
    return f"({draw(sub(operand))} {op} {draw(sub(operand))})"


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.sampled_from(["int", "double", "bool", "string"]), data=st.data(), seed=st.integers(0, 2**16))
def test_random_expressions_match_cel(kind: str, data: Any, seed: int) -> None:
    source = data.draw(expressions(kind, 4))
    assert str(compile_vector(source, TYPES).type) == kind
    rng = np.random.default_rng(seed)
    check_against_cel(source, random_env(rng, 4, items=int(rng.integers(0, 4))), 4)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.sampled_from(["int", "double", "bool", "string"]), data=st.data(), seed=st.integers(0, 2**16))
def test_random_expressions_tabulated_give_the_same_values(kind: str, data: Any, seed: int) -> None:
    check_tabulated(data.draw(expressions(kind, 4)), seed)
