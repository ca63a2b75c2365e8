"""`normsim play --terminal` under a pseudo-terminal: one episode of the party, keys typed as a person types them."""
from __future__ import annotations

import fcntl
import os
import select
import struct
import sys
import termios
import time

import numpy as np
import pytest

from normsim.demos import load_demonstrations
from normsim.worlds import make_world
from paths import ROOT
from play_plan import violating_plan

pty = pytest.importorskip("pty", reason="no pseudo-terminals here")


def _typed() -> dict[str, bytes]:
    """What xterm sends for the arrow keys in keypad mode (as curses asks), from terminfo."""
    import curses

    null = os.open(os.devnull, os.O_WRONLY)
    try:
        curses.setupterm("xterm", null)
    finally:
        os.close(null)
    return {name: curses.tigetstr(cap) for name, cap in
            (("ArrowRight", "kcuf1"), ("ArrowLeft", "kcub1"), ("ArrowUp", "kcuu1"), ("ArrowDown", "kcud1"))}


def _read(fd: int, until: float) -> bytes:
    """What the terminal showed until ``until`` (or until the program closed it)."""
    out = b""
    while time.monotonic() < until:
        ready, _, _ = select.select([fd], [], [], 0.1)
        if ready:
            try:
                chunk = os.read(fd, 65536)
            except OSError:  # (EIO: the child is gone)
                break
            if not chunk:
                break
            out += chunk
    return out


def _wait_for(fd: int, text: bytes, seconds: float, seen: bytes = b"") -> bytes:
    """``seen`` and what the terminal shows next, until ``text`` is among them (it may be already)."""
    end = time.monotonic() + seconds
    while text not in seen and time.monotonic() < end:
        seen += _read(fd, min(end, time.monotonic() + 0.5))
    return seen


def test_one_episode_in_the_terminal(tmp_path):
    path = tmp_path / "people.npz"
    keys, until, actions = violating_plan(0)
    pid, fd = pty.fork()
    if pid == 0:  # the child: normsim in the pseudo-terminal
        os.environ.update(TERM="xterm", PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
        os.execv(sys.executable, [sys.executable, "-m", "normsim.cli", "play", "cocktail_party", "--objects", "2",
                                  "--terminal", "--record", str(path), "--episodes", "1"])
    try:
        fcntl.ioctl(fd, termios.TIOCSWINSZ, struct.pack("HHHH", 50, 140, 0, 0))
        screen = _wait_for(fd, b"keys:", 120)
        assert b"normsim play: cocktail_party" in screen
        os.write(fd, b"z")  # no action: said, nothing happens
        screen = _wait_for(fd, b"is no action", 30)
        assert b"is no action" in screen
        typed = _typed()
        for key in keys:
            os.write(fd, typed.get(key, key.encode()))
            screen += _read(fd, time.monotonic() + 0.05)
        screen = _wait_for(fd, b"all episodes recorded", 60, screen)  # often shown while the keys were typed
        assert b"violated do_not_disturb on guest 1" in screen.replace(b"\x1b[1m", b"")  # (curses may bold it)
        os.write(fd, b"q")
        screen += _read(fd, time.monotonic() + 10)
    finally:
        _, status = os.waitpid(pid, 0)
        os.close(fd)
    assert os.waitstatus_to_exitcode(status) == 0, screen[-2000:]
    demos = load_demonstrations(path)
    assert demos.n_episodes == 1 and demos.actions.tolist() == actions and demos.provenance["made_by"] == "human"
    world = make_world("cocktail_party", objects=2)
    guest_1 = [j for j, inst in enumerate(world.instances) if inst.norm.id == "do_not_disturb" and inst.local == 1][0]
    assert demos.outcomes["violated"][0, guest_1] == 1 and np.sum(demos.outcomes["violated"]) == 1
