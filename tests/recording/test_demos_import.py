"""`normsim demos import`: logged trajectories (CSV, JSON Lines) as demonstrations, checked against the scenario."""
from __future__ import annotations

import json

import numpy as np
import pytest

from normsim.cli import main
from normsim.demos import load_demonstrations
from normsim.errors import DemonstrationsError
from normsim.evaluation.rollout import LearnerPolicy, rollout
from normsim.recording.importing import demonstration_rows, import_demonstrations, write_csv
from normsim.training import TrainConfig, evaluate_policy, train
from normsim.worlds import make_world

from paths import ROOT

EXAMPLE = ROOT / "examples" / "demos" / "party_2_guests.csv"
HEADER = "episode,t,x,y,action,guest[0].wants,guest[1].wants"


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_csv_round_trip_trains_the_same_cnirl(tmp_path, capsys, party):
    original = tmp_path / "expert.npz"
    assert run(capsys, "demos", "cocktail_party", "--objects", "2", "--episodes", "20", "--seed", "3", "--out", str(original))[0] == 0
    demos = load_demonstrations(original)
    table = write_csv(demos, party, tmp_path / "expert.csv")
    imported = tmp_path / "imported.npz"
    code, out, err = run(capsys, "demos", "import", str(table), "--scenario", "cocktail_party", "--objects", "2",
                         "--out", str(imported))
    assert code == 0 and "20 episodes" in out and not err
    again = load_demonstrations(imported)
    for key in ("offsets", "states", "contexts", "actions"):
        assert np.array_equal(getattr(again, key), getattr(demos, key)), key
    assert again.provenance["made_by"] == "import" and again.provenance["scenario_digest"] == demos.provenance["scenario_digest"]
    rates = []
    for name, data in (("original", demos), ("imported", again)):
        learner = train(party, data, tmp_path / name, TrainConfig(iterations=8, seed=5, pictures=False, progress=False))
        rates.append(evaluate_policy(party, LearnerPolicy(learner, party), episodes=20, seed=2))
    for key in ("help_rate", "avoid_failure_rate"):
        assert rates[0][key] == rates[1][key]
    assert rates[0]["norms"] == rates[1]["norms"]


def test_jsonl_and_positions_only_and_actions_only(tmp_path, party):
    demos = rollout(party, episodes=3, seed=1, record=True).demos
    rows = demonstration_rows(demos, party)
    jsonl = tmp_path / "steps.jsonl"
    jsonl.write_text("".join(json.dumps({**r, "guest[0].wants": r["guest[0].wants"] == "true",
                                          "guest[1].wants": r["guest[1].wants"] == "true"}) + "\n" for r in rows))
    assert np.array_equal(import_demonstrations(jsonl, party).actions, demos.actions)
    # Actions only: the cells follow from the start.
    actions_only = tmp_path / "actions.csv"
    actions_only.write_text("episode,t,action,guest[0].wants,guest[1].wants\n" + "".join(
        f"{r['episode']},{r['t']},{r['action']},{r['guest[0].wants']},{r['guest[1].wants']}\n" for r in rows))
    assert np.array_equal(import_demonstrations(actions_only, party).states, demos.states)
    # Positions only: each action is read off the next row; an episode's last row is where it ended.
    positions = tmp_path / "positions.csv"
    lines = []
    for e in range(demos.n_episodes):
        episode = [r for r in rows if r["episode"] == e]
        last = party.mdp.next_state[demos.states[demos.offsets[e + 1] - 1], demos.actions[demos.offsets[e + 1] - 1]]
        x, y = party.mdp.cells[last]
        episode.append({**episode[-1], "t": len(episode), "x": x, "y": y})
        lines += [f"{r['episode']},{r['t']},{r['x']},{r['y']},{r['guest[0].wants']},{r['guest[1].wants']}\n" for r in episode]
    positions.write_text("episode,t,x,y,guest[0].wants,guest[1].wants\n" + "".join(lines))
    got = import_demonstrations(positions, party)
    assert np.array_equal(got.actions, demos.actions) and np.array_equal(got.contexts, demos.contexts)


def test_ranged_statuses_round_trip_on_the_marathon(tmp_path):
    world = make_world("marathon", objects=2)
    demos = rollout(world, episodes=2, seed=4, record=True).demos
    again = import_demonstrations(write_csv(demos, world, tmp_path / "m.csv"), world)
    assert np.array_equal(again.contexts, demos.contexts) and np.array_equal(again.actions, demos.actions)


def test_the_example_file_imports(tmp_path, capsys):
    assert len(EXAMPLE.read_text().splitlines()) == 10
    code, out, err = run(capsys, "demos", "import", str(EXAMPLE), "--scenario", "cocktail_party", "--out", str(tmp_path / "d.npz"))
    assert code == 0 and not err, err
    assert load_demonstrations(tmp_path / "d.npz").n_episodes == 2


GOOD = [f"0,{t},4,{t},up,false,false" for t in range(3)]  # three steps up from the start (4, 0)
MALFORMED = {  # name: (file text, line, what the message says)
    "unknown column": (HEADER + ",mood\n" + "\n".join(g + ",happy" for g in GOOD), 1, "mood: unknown column"),
    "guest beyond --objects": (HEADER.replace("guest[1]", "guest[5]") + "\n" + "\n".join(GOOD), 1, "no guest 5"),
    "undeclared status field": (HEADER.replace("guest[1].wants", "guest[1].thirst") + "\n" + "\n".join(GOOD), 1,
                                "declares no status field 'thirst'"),
    "missing context column": (HEADER.rsplit(",", 1)[0] + "\n" + "\n".join(g.rsplit(",", 1)[0] for g in GOOD), 1,
                               "guest[1].wants: missing column"),
    "status outside its type": (HEADER + "\n" + "\n".join(GOOD[:2] + ["0,2,4,2,up,maybe,false"]), 4, "not a bool"),
    "int status not an int": (HEADER + ",guest[0].want_start\n" + "\n".join(g + ",3" for g in GOOD[:1]) + "\n0,1,4,1,up,false,false,2.5",
                              3, "guest[0].want_start: not an integer"),
    "off the grid": (HEADER + "\n" + "\n".join(GOOD[:1] + ["0,1,4,15,up,false,false"]), 3, "y: 15 is off the 15 x 15 grid"),
    "jump of two cells": (HEADER + "\n" + "\n".join(GOOD[:1] + ["0,1,4,2,up,false,false"]), 3, "impossible move: 'up' at line 2"),
    "move off the edge": (HEADER + "\n" + "\n".join(GOOD[:1] + ["0,1,4,1,down,false,false", "0,2,4,0,down,false,false"]), 4,
                          "'down' is not possible at (4, 0)"),
    "not an action": (HEADER + "\n" + "\n".join(GOOD[:2] + ["0,2,4,2,jump,false,false"]), 4, "not an action of this scenario: 'jump'"),
    "t skips": (HEADER + "\n" + "\n".join([GOOD[0], GOOD[2]]), 3, "expected t = 1"),
    "episodes interleaved": (HEADER + "\n" + "\n".join([GOOD[0], "1,0,4,0,up,false,false", "0,1,4,1,up,false,false"]), 4,
                             "episode 0 again after episode 1"),
    "ragged row": (HEADER + "\n" + "\n".join(GOOD[:1] + ["0,1,4,1,up,false"]), 3, "6 fields, the header (line 1) has 7"),
    "step after the goal": (HEADER + "\n0,0,14,14,stay,false,false", 2, "at the goal (14, 14)"),
}


@pytest.mark.parametrize("name", list(MALFORMED))
def test_malformed_csv_is_refused_at_its_line(tmp_path, capsys, name):
    text, line, reason = MALFORMED[name]
    path = tmp_path / "bad.csv"
    path.write_text(text + "\n")
    out = tmp_path / "out.npz"
    code, _, err = run(capsys, "demos", "import", str(path), "--scenario", "cocktail_party", "--out", str(out))
    assert code == 2 and not out.exists()
    assert err.startswith(f"normsim: {path}:{line}: ") and reason in err and len(err.strip().splitlines()) == 1, err


def test_malformed_jsonl_is_refused_at_its_line(tmp_path, party):
    path = tmp_path / "bad.jsonl"
    good = {"episode": 0, "t": 0, "x": 4, "y": 0, "action": "up", "guest[0].wants": False, "guest[1].wants": True}
    path.write_text(json.dumps(good) + "\n{not json\n")
    with pytest.raises(DemonstrationsError, match=r"bad.jsonl:2: not a JSON object"):
        import_demonstrations(path, party)
    path.write_text(json.dumps(good) + "\n" + json.dumps({k: v for k, v in good.items() if k != "action"}) + "\n")
    with pytest.raises(DemonstrationsError, match=r"bad.jsonl:2: action: missing"):
        import_demonstrations(path, party)


def test_demos_scenario_form_still_works(tmp_path, capsys):
    code, out, _ = run(capsys, "demos", "cocktail_party", "--episodes", "2", "--out", str(tmp_path / "d.npz"))
    assert code == 0 and "2 episodes" in out
    code, _, err = run(capsys, "demos", "import", "--help")
    assert code == 0
