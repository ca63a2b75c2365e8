"""House rules read from normsim's source: no function longer than 80 lines.

A function that must stay longer carries ``# long: <reason>`` on its ``def`` line; the reason is
the review, so an empty one does not count."""
from __future__ import annotations

import ast
import re
from pathlib import Path

from paths import ROOT

PACKAGE = ROOT / "normsim"
MAX_LINES = 80
REASON = re.compile(r"#\s*long:\s*\S")


def long_functions(root: Path = PACKAGE, limit: int = MAX_LINES) -> list[str]:
    """``path:line name (N lines)`` for every function or method over ``limit`` lines (decorators
    excluded, the ``def`` line and the docstring included) without a ``# long:`` reason."""
    found = []
    for path in sorted(root.rglob("*.py")):
        lines = path.read_text().splitlines()
        for node in ast.walk(ast.parse("\n".join(lines), str(path))):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            length = node.end_lineno - node.lineno + 1
            if length > limit and not REASON.search(lines[node.lineno - 1]):
                found.append(f"{path.relative_to(root.parent)}:{node.lineno} {node.name} ({length} lines)")
    return found


def test_no_function_over_80_lines():
    assert long_functions() == []


def test_the_check_sees_a_long_function_and_honours_a_reason(tmp_path):
    body = "".join(f"    x{i} = {i}\n" for i in range(MAX_LINES))
    (tmp_path / "a.py").write_text("def too_long():\n" + body)
    (tmp_path / "b.py").write_text("def kept():  # long: one table, read top to bottom\n" + body)
    (tmp_path / "c.py").write_text("def fits():\n" + body[: body.rindex("    x")])
    assert long_functions(tmp_path) == [f"{tmp_path.name}/a.py:1 too_long ({MAX_LINES + 1} lines)"]


if __name__ == "__main__":  # a list to plan the splits with
    print("\n".join(long_functions()) or "none")
