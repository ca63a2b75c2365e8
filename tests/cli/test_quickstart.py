"""`normsim quickstart` explains itself: what each rate means, which way is good, the pictures, what next."""
from __future__ import annotations

from pathlib import Path

from normsim.cli import main
from normsim.testing import check_plot


def test_quickstart_explains_its_numbers_and_pictures(tmp_path, capsys):
    assert main(["quickstart", "--out", str(tmp_path), "--demos", "30", "--iterations", "12", "--episodes", "10"]) == 0
    out = capsys.readouterr().out
    assert "help: " in out and "(higher is better)" in out and "avoid-failure: " in out and "(lower is better)" in out
    pictures = [Path(line.strip()) for line in out.split("pictures in")[1].split("next:")[0].splitlines()[1:]]
    assert {p.name for p in pictures} == {"activation.png", "reward_maps.png", "training_curve.png"}
    check_plot(tmp_path / "model" / "training_curve.png")  # evaluated during training: the curve has points
    assert len([line for line in out.split("next:")[1].splitlines() if line.strip().startswith("normsim ")]) == 3
