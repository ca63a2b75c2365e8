"""`normsim reproduce fig4 --quick`: the paper's Fig. 4 in under a minute, with its numbers."""
from __future__ import annotations

import json

from normsim.cli import main


def test_fig4_quick(tmp_path, capsys):
    assert main(["reproduce", "fig4", "--quick", "--out", str(tmp_path)]) == 0
    for name in ("fig4a_party_help.png", "fig4b_marathon_help.png", "fig4c_marathon_avoid.png"):
        assert (tmp_path / name).stat().st_size > 5000
    numbers = json.loads((tmp_path / "fig4.json").read_text())
    for scenario in ("cocktail_party", "marathon"):
        curve = numbers[scenario]
        assert curve["iteration"] == sorted(curve["iteration"]) and len(curve["help_rate"]) == len(curve["iteration"])
        # Even the quick run learns to help: its last evaluation beats its first.
        assert curve["help_rate"][-1] > curve["help_rate"][0]
        assert 0.0 <= curve["expert_help_rate"] <= 1.0
