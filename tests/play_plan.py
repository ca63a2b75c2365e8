"""A person's key presses for one episode of the party at 2 guests that disturbs a content guest.

``violating_plan(seed)`` plays a ``PlaySession`` (no file) to find them: walk to guest 1 at
(12, 1); step off and back on until ``violated do_not_disturb on guest 1`` (the first visit may
serve it, after which it is content); then walk to the kitchen. Arrows and WASD are mixed, so
that both are pressed. The browser and the terminal tests press exactly these keys.
"""
from __future__ import annotations

from normsim.recording.session import PlaySession
from normsim.worlds import make_world

VIOLATION = "violated do_not_disturb on guest 1"
MOVES = {(1, 0): "ArrowRight", (0, 1): "w", (0, -1): "s", (-1, 0): "a"}


def violating_plan(seed: int = 0) -> tuple[list[str], int, list[int]]:
    """(keys, how many keys until the violation shows, the actions they are)."""
    session = PlaySession(make_world("cocktail_party", objects=2), seed=seed)
    session.reset()
    keys: list[str] = []

    def press(key: str) -> list[str]:
        keys.append(key)
        return session.step(session.action_for_key(key))

    def walk(x: int, y: int) -> None:
        while session.env.robot_cell != (x, y) and not session.finished:
            rx, ry = session.env.robot_cell
            press(MOVES[(1, 0)] if rx < x else MOVES[(-1, 0)] if rx > x else MOVES[(0, 1)] if ry < y else MOVES[(0, -1)])

    walk(12, 0)
    events = press("w")  # onto guest 1 at (12, 1)
    for _ in range(5):
        if any(VIOLATION in e for e in events):
            break
        press("ArrowDown")
        events = press("ArrowUp")
    assert any(VIOLATION in e for e in events), "no violation in the plan"
    until_violation = len(keys)
    walk(14, 1)
    walk(14, 14)
    assert session.finished
    return keys, until_violation, list(session.steps.actions)
