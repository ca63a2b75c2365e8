"""The text front-end of ``normsim play --terminal``: the same ``PlaySession`` in curses (standard library).

The grid is drawn as text: ``@`` the robot, ``G`` the goal, each entity by the first letter of its
status (upper case), ``+`` the robot's trajectory, ``·`` a free cell. A track much taller than wide (the marathon)
is drawn on its side, y to the right, as the GIF frames draw it.
"""
from __future__ import annotations

from typing import Any

from normsim.errors import NormsimError
from normsim.recording.session import PlayError, PlaySession

QUIT_KEYS = {ord("q")}


def play_in_terminal(session: PlaySession) -> None:
    try:
        import curses
    except ImportError:  # (Windows without windows-curses)
        raise NormsimError("--terminal needs the curses module (on Windows: pip install windows-curses); "
                           "leave --terminal out to play in a browser", field="--terminal") from None
    import os

    os.environ.setdefault("ESCDELAY", "25")  # (an arrow key's escape sequence is read at once)
    curses.wrapper(lambda screen: _loop(screen, session, curses))


def _key_name(code: int, curses: Any) -> str | None:
    """A curses key code as the session names keys (browser names), ``Enter``, or None for quit."""
    arrows = {curses.KEY_UP: "ArrowUp", curses.KEY_DOWN: "ArrowDown", curses.KEY_LEFT: "ArrowLeft", curses.KEY_RIGHT: "ArrowRight"}
    if code in arrows:
        return arrows[code]
    if code in (10, 13, curses.KEY_ENTER):
        return "Enter"
    if 0 <= code < 256:
        return chr(code).lower()
    return f"key {code}"


def _escape_sequence(screen: Any) -> str:
    """An arrow key that curses did not decode (typed before keypad mode, or another terminal's form): ESC [ C or ESC O C."""
    screen.nodelay(True)
    try:
        sequence = [screen.getch(), screen.getch()]
    finally:
        screen.nodelay(False)
    arrows = {ord("A"): "ArrowUp", ord("B"): "ArrowDown", ord("C"): "ArrowRight", ord("D"): "ArrowLeft"}
    if sequence[0] in (ord("["), ord("O")) and sequence[1] in arrows:
        return arrows[sequence[1]]
    return "Esc"


def _loop(screen: Any, session: PlaySession, curses: Any) -> None:
    curses.curs_set(0)
    screen.keypad(True)
    session.reset()
    message = ""
    while True:
        _draw(screen, session, message, curses)
        code = screen.getch()
        if code in QUIT_KEYS:
            return
        key = _escape_sequence(screen) if code == 27 else _key_name(code, curses)
        message = ""
        try:
            if key == "Enter":
                if session.finished and not session.over:
                    session.reset()
                elif not session.finished:
                    message = "finish this episode first (Enter starts the next one)"
            else:
                session.step(session.action_for_key(key))
                if session.finished:
                    message = ("all episodes recorded: q quits" if session.over else
                               "episode finished" + (" and saved" if session.store else "") + ": Enter for the next, q quits")
        except NormsimError as error:  # a key that is no action, a move off the grid, a file that cannot be written
            message = error.one_line() if not isinstance(error, PlayError) else error.message


def grid_lines(session: PlaySession) -> list[str]:
    """The grid as text, top row first."""
    world, env = session.world, session.env
    width, height = world.scenario.grid.width, world.scenario.grid.height
    cells = [["·" for _ in range(width)] for _ in range(height)]  # cells[y][x]
    for x, y in world.mdp.cells[env.trajectory].tolist():
        cells[y][x] = "+"
    for gx, gy in world.scenario.domain.goal:
        cells[gy][gx] = "G"
    for mx, my, _, status, _ in env.markers():
        x, y = int(round(mx)), int(round(my))
        if 0 <= x < width and 0 <= y < height:
            cells[y][x] = (status or "h")[0].upper()
    rx, ry = env.robot_cell
    cells[ry][rx] = "@"
    if height >= 2 * width:  # on its side: x up, y to the right
        return ["".join(cells[y][x] for y in range(height)) for x in reversed(range(width))]
    return [" ".join(row) for row in reversed(cells)]


def _draw(screen: Any, session: PlaySession, message: str, curses: Any) -> None:
    screen.erase()
    rows, columns = screen.getmaxyx()
    state = session.state()
    line = 0

    def put(text: str, attribute: int = 0) -> None:
        nonlocal line
        if line < rows - 1:
            try:
                screen.addnstr(line, 0, text, columns - 1, attribute)
            except curses.error:
                pass
        line += 1

    recording = f"  recording into {state['recording']} ({state['saved']} saved)" if state["recording"] else ""
    put(f"normsim play: {state['scenario']}  episode {state['episode']}  t={state['t']}/{state['horizon']}"
        f"{'  (finished)' if state['finished'] else ''}{recording}", curses.A_BOLD)
    put("keys: " + ", ".join(f"{k} {a}" for k, a in state["keys"].items()) + "; Enter next episode; q quit")
    put("@ robot, + its path, G goal, a guest/entity by its status' first letter (" +
        ", ".join(sorted({f"{e['status'][:1].upper()} {e['status']}" for e in state["entities"]})) + ")")
    for text in grid_lines(session):
        put("  " + text)
    put("entities: " + "; ".join(f"{e['label']} {e['status']}" for e in state["entities"]))
    put("active norms: " + (", ".join(state["active"]) or "none"))
    if state["last"]:
        metrics = ", ".join(f"{k} {'n/a' if v is None else f'{v:.3f}'}" for k, v in state["last"]["metrics"].items())
        put(f"metrics of episode {state['last']['episode']} ({state['last']['steps']} steps): {metrics}")
    put(message, curses.A_REVERSE if message else 0)
    put("events:")
    room = max(0, rows - 1 - line)
    for text in state["events"][-room:] if room else []:
        put("  " + text, curses.A_BOLD if " violated " in text else 0)
    screen.refresh()
