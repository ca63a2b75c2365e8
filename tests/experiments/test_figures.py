"""The comparison figures (Fig. 5, 6, 7) in their quick variants: files, numbers, the claims that
survive small settings. Each quick run takes about a minute on a 2-core machine."""
from __future__ import annotations

import json

from normsim.experiments import FIGURES
from normsim.testing import check_plot

SCENARIOS = ("cocktail_party", "marathon")


def check_pngs(paths, names):
    by_name = {p.name: p for p in paths}
    for name in names:
        assert name in by_name, name
        check_plot(by_name[name])


def check_curves(result: dict, learners: tuple[str, ...]):
    curves = result["curves"]
    assert tuple(curves) == learners
    iterations = curves[learners[0]]["iteration"]
    assert iterations and iterations == sorted(iterations)
    for name in learners:
        c = curves[name]
        assert c["iteration"] == iterations
        for key in ("help_rate", "avoid_failure_rate"):
            assert len(c[key]) == len(iterations)


def test_fig5_quick(tmp_path):
    paths = FIGURES["fig5"](tmp_path, quick=True)
    check_pngs(paths, ["fig5a_party_help.png", "fig5b_marathon_help.png", "fig5c_party_avoid.png", "fig5d_marathon_avoid.png"])
    numbers = json.loads((tmp_path / "fig5.json").read_text())
    assert numbers["quick"] is True
    for scenario in SCENARIOS:
        assert numbers[scenario]["setting"]["objects"] == 1
        check_curves(numbers[scenario], ("cnirl", "mlirl", "maxent", "birl"))
        birl = numbers[scenario]["over_seeds"]["birl"]  # BIRL's rows over seeds 0, 1, 2 with their range
        assert birl["seeds"] == [0, 1, 2] and set(birl["last"]) == {"0", "1", "2"}
        low, high = birl["range"]["help_rate"]
        assert low <= numbers[scenario]["curves"]["birl"]["help_rate"][-1] <= high
    # One guest is easy for everyone (the paper's sanity check): all four end up helping;
    # CNIRL, the method under test, also leaves the guest alone when it does not want
    # (20 held-out episodes: one failure is 0.05).
    party = numbers["cocktail_party"]
    for name, curve in party["curves"].items():
        assert max(curve["help_rate"][-2:]) >= 0.8, (name, curve["help_rate"])
    cnirl = party["curves"]["cnirl"]
    assert cnirl["avoid_failure_rate"][-1] <= party["expert"]["avoid_failure_rate"] + 0.1, cnirl


def test_fig6_quick(tmp_path):
    paths = FIGURES["fig6"](tmp_path, quick=True)
    check_pngs(paths, ["fig6_party.png", "fig6_marathon.png"])
    numbers = json.loads((tmp_path / "fig6.json").read_text())
    for scenario in SCENARIOS:
        rows = numbers[scenario]["rows"]
        assert set(rows) == {"CNIRL", "MLIRL", "MaxEnt IRL", "BIRL"}
        cnirl = [r for r in rows["CNIRL"] if r["seconds"] is not None]
        assert max(r["objects"] for r in cnirl) >= 20  # CNIRL goes to 20 objects
        for label in ("MLIRL", "MaxEnt IRL", "BIRL"):
            measured = [r for r in rows[label] if r["seconds"] is not None]
            stopped = [r for r in rows[label] if r["stopped"]]
            # every baseline is stopped by the time budget or the memory guard, with a reason
            assert len(stopped) == 1 and stopped[0] is rows[label][-1] and stopped[0]["seconds"] is None, rows[label]
            assert "budget" in stopped[0]["stopped"] or "memory guard" in stopped[0]["stopped"]
            assert measured[-1]["objects"] < stopped[0]["objects"] or "memory" in stopped[0]["stopped"]
            # exponential growth, counted rather than timed (a loaded machine moves seconds, and with them where the
            # budget stops a baseline: at load 9 one stopped at 3 objects): the augmented space at least doubles with
            # every object over the sizes measured
            grown = measured[-1]["augmented_states"] / measured[0]["augmented_states"]
            assert len(measured) >= 2 and grown >= 2 ** (measured[-1]["objects"] - measured[0]["objects"]), measured
            assert all(r["augmented_states"] == r["contexts"] * (225 if scenario == "cocktail_party" else 120)
                       for r in measured)
        assert "checks" in numbers and numbers["checks"][scenario]["cnirl_seconds_at_10"] is not None


def test_fig7_quick(tmp_path):
    paths = FIGURES["fig7"](tmp_path, quick=True)
    check_pngs(paths, ["fig7a_party_help.png", "fig7b_marathon_help.png", "fig7c_party_avoid.png", "fig7d_marathon_avoid.png"])
    numbers = json.loads((tmp_path / "fig7.json").read_text())
    for scenario in SCENARIOS:
        assert numbers[scenario]["setting"]["objects"] == 5
        check_curves(numbers[scenario], ("cnirl", "birl"))
        assert numbers[scenario]["curves"]["birl"]["hyperparameters"]["representation"] == "factored"
