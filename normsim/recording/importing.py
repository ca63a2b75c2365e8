"""Trajectories logged elsewhere (a robot's log, a study's table) as demonstrations: ``normsim demos import``.

A file is CSV (a header row, then one row per step) or JSON Lines (one object per step, the same
names as keys). The columns:

- ``episode``: any integer; an episode's rows are consecutive.
- ``t``: 0, 1, 2, ... within an episode.
- ``x``, ``y``: the robot's cell before it acts, and/or ``action``: the scenario's action name
  (``right``) or its index. With both, every move is checked to be the action's; with positions
  only, each action is read off the move to the next row, and an episode's last row is the cell
  it ended in (it holds no step); with actions only, the cells follow from the robot's start.
- ``KIND[i].FIELD``: entity ``i``'s declared status field, e.g. ``guest[1].wants`` (bool:
  true/false/1/0; int; float; within its ``range`` when it declares one). The context fields (what
  the robot sees) are required; the other declared fields may be given and are then checked.

Everything is checked against the scenario before anything is written: the first problem is
reported as ``FILE:LINE: COLUMN: reason`` (exit 2). An imported file has no per-episode outcomes
(the norms' counts need statuses a log may not hold); its provenance says ``made_by: import``.
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from normsim.demos import Demonstrations, save_demonstrations
from normsim.errors import DemonstrationsError
from normsim.files import FileRefused, read_regular

MAX_IMPORT_BYTES = 256 * 1024 * 1024
KNOWN = ("episode", "t", "x", "y", "action")
_STATUS_COLUMN = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\[(\d+)\]\.([A-Za-z_][A-Za-z0-9_]*)$")
_TRUE, _FALSE = {"true", "1", "1.0"}, {"false", "0", "0.0"}


@dataclass(frozen=True)
class StatusColumn:
    kind: str
    entity: int
    field: str
    type: str  # bool, int or float
    range: tuple[float, float] | None
    context: int | None  # its column in the robot's context vector, None when the robot does not see it


def status_columns(world: Any) -> dict[str, StatusColumn]:
    """Every declared status field of every entity, by its column name ``kind[i].field``."""
    context = {name: j for j, name in enumerate(world.context_columns)}
    out = {}
    for layout in world.kinds.values():
        for i in range(layout.count):
            for name, spec in layout.spec.status.items():
                column = f"{layout.name}[{i}].{name}"
                bounds = None if spec.range is None else (float(spec.range[0]), float(spec.range[1]))
                out[column] = StatusColumn(layout.name, i, name, spec.type, bounds, context.get(column))
    return out


class _Problem(Exception):
    """One refusal: at ``line`` (None: the file), in ``column``."""

    def __init__(self, line: int | None, column: str | None, message: str):
        super().__init__(message)
        self.line, self.column, self.message = line, column, message


# --- reading rows ---------------------------------------------------------------------------
def _text(path: Path) -> str:
    try:
        data = read_regular(path, MAX_IMPORT_BYTES)
    except FileRefused as error:
        raise _Problem(None, None, str(error)) from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        line = data[: error.start].count(b"\n") + 1
        raise _Problem(line, None, "not UTF-8 text") from None


def _csv_rows(text: str) -> Iterator[tuple[int, list[str], dict[str, str]]]:
    """(line, header, row) per data row; the header is the first row."""
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next((row for row in reader if row), None)
        if header is None:
            raise _Problem(None, None, "empty file: expected a header row (episode,t,x,y,action,...)")
        header = [name.strip() for name in header]
        for row in reader:
            if not row or (len(row) == 1 and not row[0].strip()):
                continue  # a blank line
            if len(row) != len(header):
                raise _Problem(reader.line_num, None, f"{len(row)} fields, the header (line 1) has {len(header)}")
            yield reader.line_num, header, {name: value.strip() for name, value in zip(header, row)}
    except csv.Error as error:
        raise _Problem(reader.line_num, None, f"not CSV: {error}") from None


def _jsonl_rows(text: str) -> Iterator[tuple[int, list[str], dict[str, str]]]:
    header: list[str] | None = None
    for line, raw in enumerate(text.splitlines(), start=1):
        if not raw.strip():
            continue
        try:
            item = json.loads(raw)
        except ValueError as error:
            raise _Problem(line, None, f"not a JSON object ({str(error).split(':')[0]})") from None
        if not isinstance(item, dict):
            raise _Problem(line, None, f"expected a JSON object, found {type(item).__name__}")
        if header is None:
            header = list(item)
        elif set(item) != set(header):
            missing, extra = sorted(set(header) - set(item)), sorted(set(item) - set(header))
            column = (missing or extra)[0]
            raise _Problem(line, column, f"{'missing' if missing else 'not on the first line'} (every line has the same keys)")
        yield line, header, {key: _json_text(value) for key, value in item.items()}
    if header is None:
        raise _Problem(None, None, "empty file: expected one JSON object per step")


def _json_text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return ""
    return str(value) if not isinstance(value, (dict, list)) else json.dumps(value)


def _rows(path: Path) -> Iterator[tuple[int, list[str], dict[str, str]]]:
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".jsonl"):
        raise _Problem(None, None, f"expected a .csv or .jsonl file, not {suffix or 'a file without a suffix'}")
    text = _text(path)
    return _csv_rows(text) if suffix == ".csv" else _jsonl_rows(text)


# --- checking -----------------------------------------------------------------------------
def _check_header(header: list[str], columns: dict[str, StatusColumn], world: Any) -> None:
    seen = set()
    for name in header:
        if name in seen:
            raise _Problem(1, name, "appears twice in the header")
        seen.add(name)
        if name in KNOWN or name in columns:
            continue
        match = _STATUS_COLUMN.match(name)
        if match and match.group(1) in world.kinds:
            layout = world.kinds[match.group(1)]
            if int(match.group(2)) >= layout.count:
                raise _Problem(1, name, f"no {layout.name} {match.group(2)}: this scenario has {layout.describe()} (see --objects)")
            declared = ", ".join(layout.spec.status) or "none"
            raise _Problem(1, name, f"{layout.name} declares no status field '{match.group(3)}' (declared: {declared})")
        raise _Problem(1, name, f"unknown column: expected {', '.join(KNOWN)} or KIND[i].FIELD "
                       f"(this scenario's: {', '.join(list(columns)[:6])}{', ...' if len(columns) > 6 else ''})")
    for name in ("episode", "t"):
        if name not in seen:
            raise _Problem(1, name, "missing column")
    if ("x" in seen) != ("y" in seen):
        raise _Problem(1, "y" if "x" in seen else "x", "missing column: x and y come together")
    if "x" not in seen and "action" not in seen:
        raise _Problem(1, "action", "missing column: give the robot's x and y, its action, or both")
    missing = [name for name, column in columns.items() if column.context is not None and name not in seen]
    if missing:
        raise _Problem(1, missing[0], f"missing column: the robot sees this status ({len(missing)} such columns missing)")


def _integer(text: str, line: int, column: str) -> int:
    try:
        value = float(text) if text and not text.lstrip("+-").isdigit() else int(text)
    except ValueError:
        raise _Problem(line, column, f"not an integer: {text[:40]!r}") from None
    if isinstance(value, float) and not value.is_integer():
        raise _Problem(line, column, f"not an integer: {text[:40]!r}")
    return int(value)


def _status(text: str, column: StatusColumn, line: int, name: str) -> float:
    """A status value as a number (bool as 0/1), checked against its declared type and range."""
    if column.type == "bool":
        lowered = text.lower()
        if lowered not in _TRUE | _FALSE:
            raise _Problem(line, name, f"not a bool (true/false/1/0): {text[:40]!r}")
        return 1.0 if lowered in _TRUE else 0.0
    if column.type == "int":
        value = float(_integer(text, line, name))
    else:
        try:
            value = float(text)
        except ValueError:
            raise _Problem(line, name, f"not a number: {text[:40]!r}") from None
        if not math.isfinite(value):
            raise _Problem(line, name, f"not a finite number: {text[:40]!r}")
    if column.range is not None and not column.range[0] <= value <= column.range[1]:
        raise _Problem(line, name, f"{text[:40]} is outside the declared range [{column.range[0]:g}, {column.range[1]:g}]")
    return value


def _action(text: str, world: Any, line: int) -> int:
    names = world.mdp.action_names
    if text in names:
        return names.index(text)
    if text.isdigit() and int(text) < len(names):
        return int(text)
    raise _Problem(line, "action", f"not an action of this scenario: {text[:40]!r} (actions: {', '.join(names)}, or 0..{len(names) - 1})")


@dataclass
class _Row:
    line: int
    cell: tuple[int, int] | None
    action: int | None
    context: np.ndarray  # [C] raw values (before scaling)


def _parse_row(line: int, row: dict[str, str], columns: dict[str, StatusColumn], world: Any) -> _Row:
    grid = world.scenario.grid
    for name, text in row.items():
        if text == "" and (name in KNOWN or columns[name].context is not None):
            raise _Problem(line, name, "empty")
    cell = None
    if "x" in row:
        cell = (_integer(row["x"], line, "x"), _integer(row["y"], line, "y"))
        for value, axis, size in ((cell[0], "x", grid.width), (cell[1], "y", grid.height)):
            if not 0 <= value < size:
                raise _Problem(line, axis, f"{value} is off the {grid.width} x {grid.height} grid (0..{size - 1})")
    action = _action(row["action"], world, line) if "action" in row else None
    context = np.zeros(world.context_size)
    for name, text in row.items():
        column = columns.get(name)
        if column is None or text == "":
            continue
        value = _status(text, column, line, name)
        if column.context is not None:
            context[column.context] = value
    return _Row(line, cell, action, context)


def _episodes(rows: Iterator[tuple[int, list[str], dict[str, str]]], world: Any) -> Iterator[list[_Row]]:
    """Parsed rows, episode by episode (checked: consecutive episodes, t = 0, 1, ...)."""
    columns = status_columns(world)
    current: list[_Row] = []
    episode, done = None, set()
    checked = False
    for line, header, row in rows:
        if not checked:
            _check_header(header, columns, world)
            checked = True
        number = _integer(row["episode"], line, "episode") if row["episode"] else None
        if number is None:
            raise _Problem(line, "episode", "empty")
        if number != episode:
            if number in done:
                raise _Problem(line, "episode", f"episode {number} again after episode {episode}: an episode's rows must be consecutive")
            if current:
                yield current
            done.add(episode)
            episode, current = number, []
        t = _integer(row["t"], line, "t") if row["t"] else None
        if t != len(current):
            raise _Problem(line, "t", f"expected t = {len(current)} (episode {episode}'s rows run 0, 1, 2, ...), found {row['t'][:20]!r}")
        current.append(_parse_row(line, row, columns, world))
    if not checked:
        raise _Problem(None, None, "no rows after the header")
    if current:
        yield current


def _steps(rows: list[_Row], world: Any) -> tuple[list[int], list[int], list[np.ndarray]]:
    """An episode's (states, actions, raw contexts), each move checked against the robot's MDP."""
    mdp, horizon = world.mdp, world.scenario.horizon
    cells = lambda s: tuple(int(v) for v in mdp.cells[s])  # noqa: E731
    positions_only = rows[0].action is None
    if rows[0].cell is None:  # actions only: the cells follow from the start
        state = mdp.start
        cells_of = []
        for row in rows:
            cells_of.append(state)
            if mdp.valid[state, row.action]:
                state = int(mdp.next_state[state, row.action])
    else:
        cells_of = [world.state_of(*row.cell) for row in rows]
    steps = rows[:-1] if positions_only else rows
    states, actions, contexts = [], [], []
    for i, row in enumerate(steps):
        s = cells_of[i]
        if mdp.terminal[s]:
            raise _Problem(row.line, "x" if row.cell else "action", f"the robot is at the goal {cells(s)}: the episode ended "
                           f"there, and no step may follow (start a new episode)")
        if positions_only:
            reach = np.flatnonzero(mdp.valid[s] & (mdp.next_state[s] == cells_of[i + 1]))
            if not len(reach):
                raise _Problem(rows[i + 1].line, "x", f"impossible move: no action leads from {cells(s)} (line {row.line}) "
                               f"to {cells(cells_of[i + 1])}")
            action = int(reach[0])
        else:
            action = row.action
            name = mdp.action_names[action]
            if not mdp.valid[s, action]:
                raise _Problem(row.line, "action", f"impossible move: '{name}' is not possible at {cells(s)} (the grid ends there)")
            arrive = int(mdp.next_state[s, action])
            if i + 1 < len(rows) and rows[i + 1].cell is not None and cells_of[i + 1] != arrive:
                raise _Problem(rows[i + 1].line, "x", f"impossible move: '{name}' at line {row.line} leads from {cells(s)} "
                               f"to {cells(arrive)}, this row is at {cells(cells_of[i + 1])}")
        if len(states) >= horizon:
            raise _Problem(row.line, "t", f"the episode is longer than the scenario's horizon of {horizon} steps")
        states.append(s)
        actions.append(action)
        contexts.append(row.context)
    return states, actions, contexts


def _scaled(raw: np.ndarray, world: Any) -> np.ndarray:
    """Raw statuses [T, C] as the robot sees them: bools as 0/1, numbers scaled from their range (as ``NormEnv.context``)."""
    out = raw.astype(np.float64)
    j = 0
    for layout in world.context_kinds:
        for _ in range(layout.count):
            for bounds in layout.context_ranges:
                if bounds is not None:
                    out[:, j] = np.clip((out[:, j] - bounds[0]) / (bounds[1] - bounds[0]), 0.0, 1.0)
                j += 1
    return out.astype(np.float32)


def import_demonstrations(path: str | Path, world: Any) -> Demonstrations:
    """Read and check a CSV or JSON Lines file of steps; any problem is a DemonstrationsError at its line."""
    from normsim.provenance import demos_provenance

    path = Path(path)
    states, actions, contexts, lengths = [], [], [], []
    try:
        for rows in _episodes(_rows(path), world):
            s, a, c = _steps(rows, world)
            states += s
            actions += a
            contexts += c
            lengths.append(len(s))
    except _Problem as problem:
        raise DemonstrationsError(problem.message, file=str(path), line=problem.line, field=problem.column) from None
    if not states:
        raise DemonstrationsError("no steps to learn from", file=str(path))
    raw = np.asarray(contexts, np.float64).reshape(len(states), world.context_size)
    source = {"made_by": "import", "source": path.name, "source_sha256": hashlib.sha256(path.read_bytes()).hexdigest()[:16]}
    return Demonstrations(
        offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        states=np.asarray(states, np.int64),
        contexts=_scaled(raw, world),
        actions=np.asarray(actions, np.int64),
        scenario=world.scenario.resolved_yaml(),
        seed=0,
        provenance={**demos_provenance(world), **source},
    )


# --- writing rows (the other way: demonstrations as a table) --------------------------------
def demonstration_rows(demos: Demonstrations, world: Any) -> list[dict[str, Any]]:
    """One dict per step (episode, t, x, y, action, context columns as raw values): what ``import`` reads."""
    names = world.mdp.action_names
    columns = [(name, c) for name, c in status_columns(world).items() if c.context is not None]
    columns.sort(key=lambda item: item[1].context)
    rows = []
    for e in range(demos.n_episodes):
        for t, step in enumerate(range(demos.offsets[e], demos.offsets[e + 1])):
            x, y = (int(v) for v in world.mdp.cells[demos.states[step]])
            row: dict[str, Any] = {"episode": e, "t": t, "x": x, "y": y, "action": names[demos.actions[step]]}
            for name, column in columns:
                value = float(demos.contexts[step, column.context])
                if column.type == "bool":
                    row[name] = "true" if value >= 0.5 else "false"
                else:
                    low, high = column.range
                    raw = low + value * (high - low)
                    row[name] = int(round(raw)) if column.type == "int" else repr(raw)
            rows.append(row)
    return rows


def write_csv(demos: Demonstrations, world: Any, path: str | Path) -> Path:
    from normsim.files import write_atomic

    rows = demonstration_rows(demos, world)
    buffer = io.StringIO(newline="")
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]) if rows else list(KNOWN), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_atomic(path, buffer.getvalue())
    return Path(path)


# --- the command ----------------------------------------------------------------------------
def add_import_parser(sub: Any) -> None:
    """``normsim demos import`` (registered as ``demos-import``; ``cli.main`` routes ``demos import`` to it)."""
    from normsim import cliargs

    p = sub.add_parser("demos-import", prog="normsim demos import", help=argparse.SUPPRESS,
                       description="Import logged trajectories (CSV or JSON Lines, one row per step) as demonstrations. "
                                   "Columns: episode, t, x and y and/or action, KIND[i].FIELD per status field "
                                   "(see examples/demos/party_2_guests.csv and docs/learning-from-people.md).")
    p.add_argument("file", help="a .csv or .jsonl file")
    p.add_argument("--scenario", required=True, help="the scenario the steps were taken in (a name or a file)")
    p.add_argument("--objects", type=cliargs.count(1), help="number of guests or supply locations")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario value")
    p.add_argument("--out", required=True, help="the .npz file to write")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")


def cmd_demos_import(args: argparse.Namespace) -> int:
    from normsim import cliargs

    cliargs.output_file(args.out, overwrite=args.overwrite)
    world = cliargs.world(args)
    demos = import_demonstrations(args.file, world)
    save_demonstrations(demos, args.out)
    print(f"{args.out}: {demos.n_episodes} episodes, {demos.n_steps} steps of {world.scenario.name} "
          f"({cliargs.objects(world)}) imported from {args.file}")
    return 0
