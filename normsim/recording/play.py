"""``normsim play``: a person drives the robot (a browser page, or ``--terminal``), and each finished
episode is appended to ``--record``'s demonstrations file."""
from __future__ import annotations

import argparse
import sys
from typing import Any

from normsim import cliargs


def _port(text: str) -> int:
    value = cliargs.count(0)(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"a port is in 0..65535, got {text[:20]}")
    return value


def add_play_parser(sub: Any) -> None:
    p = sub.add_parser("play", help="drive the robot yourself (browser page or --terminal) and record demonstrations",
                       description="Drive the robot with the arrow keys or WASD (space or x: stay). Each finished "
                                   "episode is appended to --record (provenance: human), so a closed tab or a "
                                   "stopped server loses at most the episode in progress.")
    cliargs.scenario_args(p)
    p.add_argument("--record", metavar="FILE.npz", help="append each finished episode to this demonstrations file")
    p.add_argument("--episodes", type=cliargs.count(1), help="stop after this many episodes (default: until Ctrl-C)")
    p.add_argument("--seed", type=cliargs.seed, help="episode e plays the world of seed (SEED, e); a file being "
                   "added to keeps its own (default 0)")
    p.add_argument("--port", type=_port, default=8765, help="the page's port on 127.0.0.1 (0: any free one; default 8765)")
    p.add_argument("--terminal", action="store_true", help="play in this terminal (curses) instead of a browser")


def cmd_play(args: argparse.Namespace) -> int:
    from normsim.recording.session import PlaySession
    from normsim.recording.store import EpisodeStore

    world = cliargs.world(args)
    store = None
    if args.record:
        cliargs.output_file(args.record, "--record", overwrite=True)  # (an existing file is added to)
        store = EpisodeStore(args.record, world, args.seed).open()
    try:
        session = PlaySession(world, store, args.episodes, seed=args.seed or 0)
        try:
            if args.terminal:
                from normsim.recording.terminal import play_in_terminal

                play_in_terminal(session)
            else:
                from normsim.recording.web import serve

                serve(session, args.port, announce=lambda url: print(
                    f"normsim play: open {url} in a browser (served on this machine only; Ctrl-C stops)", flush=True))
        except KeyboardInterrupt:
            pass
    finally:
        if store is not None:
            store.close()
    _summary(session)
    return 0


def _summary(session: Any) -> None:
    lost = "" if session.finished else f"; the episode in progress ({len(session.steps.actions)} steps) was not saved"
    where = f", {session.store.episodes} episodes in {session.store.path}" if session.store is not None else " (not recorded: see --record)"
    print(f"normsim play: {session.played} episodes played{where}{lost}", file=sys.stderr if lost else sys.stdout)

