"""Progress for long loops: a tqdm bar on a terminal, a plain line every few seconds otherwise.

tqdm redraws its bar with carriage returns, which fill a log file or a CI page with
hundreds of partial lines; so the choice is made here, once, by whether stderr is a
terminal. Both objects offer the part of tqdm's interface normsim uses: ``update``,
``set_postfix``, ``write``, ``close``, a settable ``total``.
"""
from __future__ import annotations

import sys
import time
from typing import Any, TextIO

from tqdm.auto import tqdm

PLAIN_INTERVAL_S = 10.0


class PlainProgress:
    """``desc: n/total unit (k=v, ...)`` on its own line, at most every ``interval`` seconds, and at the end."""

    def __init__(self, total: int | None = None, initial: int = 0, desc: str = "", unit: str = "it",
                 disable: bool = False, interval: float = PLAIN_INTERVAL_S, file: TextIO | None = None) -> None:
        self.total, self.n, self.desc, self.unit, self.disable = total, initial, desc, unit, disable
        self.interval, self.file = interval, file
        self._postfix = ""
        self._start = self._last = time.monotonic()

    def _out(self) -> TextIO:
        return self.file or sys.stderr

    def _line(self) -> str:
        of = f"/{self.total}" if self.total is not None else ""
        postfix = f" ({self._postfix})" if self._postfix else ""
        return f"{self.desc}: {self.n}{of} {self.unit}{postfix} [{time.monotonic() - self._start:.0f} s]"

    def _maybe_print(self, force: bool = False) -> None:
        now = time.monotonic()
        if not self.disable and (force or now - self._last >= self.interval):
            print(self._line(), file=self._out(), flush=True)
            self._last = now

    def update(self, n: int = 1) -> None:
        self.n += n
        self._maybe_print()

    def set_postfix(self, **values: Any) -> None:
        self._postfix = ", ".join(f"{k}={v}" for k, v in values.items())

    def write(self, message: str) -> None:
        print(message, file=self._out(), flush=True)

    def close(self) -> None:
        self._maybe_print(force=True)
        self.disable = True  # a second close prints nothing


def on_terminal(stream: TextIO | None = None) -> bool:
    stream = sys.stderr if stream is None else stream
    return bool(getattr(stream, "isatty", lambda: False)())


def progress(total: int | None = None, *, initial: int = 0, desc: str = "", unit: str = "it", disable: bool = False,
             **tqdm_options: Any) -> tqdm | PlainProgress:
    """A progress reporter: tqdm (with ``tqdm_options``) on a terminal, ``PlainProgress`` otherwise."""
    if on_terminal():
        return tqdm(total=total, initial=initial, desc=desc, unit=unit, disable=disable, **tqdm_options)
    return PlainProgress(total=total, initial=initial, desc=desc, unit=unit, disable=disable)
