"""`normsim reproduce fig4 --quick`: the paper's Fig. 4 in under a minute, with its numbers."""
from __future__ import annotations

import json

from normsim.cli import main
from normsim.testing import check_plot


def test_fig4_quick(tmp_path, capsys):
    assert main(["reproduce", "fig4", "--quick", "--out", str(tmp_path)]) == 0
    for name in ("fig4a_party_help.png", "fig4b_marathon_help.png", "fig4c_marathon_avoid.png"):
        check_plot(tmp_path / name)
    numbers = json.loads((tmp_path / "fig4.json").read_text())
    for scenario in ("cocktail_party", "marathon"):
        curve = numbers[scenario]
        assert curve["iteration"] == sorted(curve["iteration"]) and len(curve["help_rate"]) == len(curve["iteration"])
        # Even the quick run (60 iterations, 30 held-out episodes: one failure is ~0.03) ends near the
        # expert: it helps as often and avoids as well, within the noise of so few episodes.
        assert curve["help_rate"][-1] >= 0.95 * curve["expert_help_rate"], curve
        assert curve["avoid_failure_rate"][-1] <= curve["expert_avoid_failure_rate"] + 0.1, curve
