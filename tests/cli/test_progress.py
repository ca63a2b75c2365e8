"""Progress: tqdm's redrawn bar on a terminal only; elsewhere plain lines, never a carriage return."""
from __future__ import annotations

import io

from normsim.progress import PlainProgress, progress


def test_off_a_terminal_progress_is_plain_lines(capsys):
    bar = progress(total=3, desc="jobs", unit="job")  # pytest's captured stderr is no terminal
    assert isinstance(bar, PlainProgress)
    for _ in range(3):
        bar.update(1)
    bar.set_postfix(failed=0)
    bar.close()
    err = capsys.readouterr().err
    assert "\r" not in err and err.strip().splitlines()[-1].startswith("jobs: 3/3 job (failed=0)")


def test_plain_progress_prints_at_most_every_interval():
    out = io.StringIO()
    bar = PlainProgress(total=1000, desc="it", interval=3600, file=out)
    for _ in range(1000):
        bar.update(1)
    assert out.getvalue() == ""  # within the interval: silent
    bar.close()
    bar.close()
    assert len(out.getvalue().splitlines()) == 1  # the final line, once
    quiet = io.StringIO()
    PlainProgress(total=1, disable=True, file=quiet, interval=0).close()
    assert quiet.getvalue() == ""
