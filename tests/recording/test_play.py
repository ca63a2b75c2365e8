"""`normsim play`'s game without a browser: the session, the file it appends to, the JSON API, a killed server."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import urllib.error
import urllib.request

import numpy as np
import pytest

from normsim.demos import load_demonstrations
from normsim.evaluation.rollout import rollout
from normsim.recording.session import PlayError, PlaySession
from normsim.recording.store import EpisodeStore, RecordingError
from normsim.recording.web import make_server
from normsim.worlds import make_world
from paths import ROOT
from play_plan import VIOLATION, violating_plan


def test_a_session_is_a_rollout_with_the_actions_pressed(party, tmp_path):
    """Fed the expert's actions, a session records what `rollout` records: same worlds, statuses, counts."""
    expert = rollout(party, episodes=3, seed=5, record=True).demos
    store = EpisodeStore(tmp_path / "me.npz", party, seed=5).open()
    session = PlaySession(party, store)
    for e in range(3):
        session.reset()
        for a in expert.actions[expert.offsets[e]:expert.offsets[e + 1]]:
            session.step(int(a))
        assert session.finished and store.episodes == e + 1
    store.close()
    mine = load_demonstrations(tmp_path / "me.npz")
    for key in ("offsets", "states", "contexts", "actions"):
        assert np.array_equal(getattr(mine, key), getattr(expert, key)), key
    for key, value in expert.outcomes.items():
        assert np.array_equal(mine.outcomes[key], value), key
    assert mine.provenance["made_by"] == "human" and mine.seed == 5 and "scenario_digest" in mine.provenance


def test_bad_input_is_refused_and_loses_nothing(party, tmp_path):
    store = EpisodeStore(tmp_path / "me.npz", party).open()
    session = PlaySession(party, store, episodes=1)
    session.reset()
    session.step("right")
    with pytest.raises(PlayError, match="key 'q' is no action"):
        session.action_for_key("q")
    with pytest.raises(PlayError, match=r"'down' is not possible at \(5, 0\)"):
        session.step("down")
    with pytest.raises(PlayError, match="episode 3 is not begun; this is episode 0"):
        session.step("up", episode=3)
    assert session.steps.actions == [0] and session.env.t == 1  # nothing happened
    keys, _, actions = violating_plan(0)
    session2 = PlaySession(party, None, episodes=1)
    session2.reset()
    for key in keys:
        session2.step(session2.action_for_key(key))
    with pytest.raises(PlayError, match="episode 0 is finished"):
        session2.step("up", episode=0)
    with pytest.raises(PlayError, match="all 1 episodes are recorded"):
        session2.reset()
    store.close()


def test_one_recorder_per_file_and_only_human_files(party, tmp_path):
    path = tmp_path / "me.npz"
    first = EpisodeStore(path, party).open()
    with pytest.raises(RecordingError, match="is being recorded into by another `normsim play`"):
        EpisodeStore(path, party).open()
    first.close()
    EpisodeStore(path, party).open().close()  # free again
    expert = tmp_path / "expert.npz"
    from normsim.cli import main

    assert main(["demos", "cocktail_party", "--episodes", "1", "--out", str(expert)]) == 0
    with pytest.raises(RecordingError, match="made by expert"):
        EpisodeStore(expert, party).open()


def test_a_file_is_added_to_with_its_own_seed(party, tmp_path):
    path = tmp_path / "me.npz"
    keys, _, actions = violating_plan(0)
    for round_ in range(2):
        store = EpisodeStore(path, party).open()
        session = PlaySession(party, store, episodes=1)
        session.reset()
        assert session.episode == round_
        for a in [0] * 10 + [2] * 14:  # right x10, up x14: (14, 14)
            session.step(a)
        store.close()
    demos = load_demonstrations(path)
    assert demos.n_episodes == 2 and demos.seed == 0
    with pytest.raises(RecordingError, match="was recorded with seed 0"):
        EpisodeStore(path, party, seed=3).open()
    with pytest.raises(RecordingError, match="holds episodes of cocktail_party with 2 guests; this is cocktail_party with 3"):
        EpisodeStore(path, make_world("cocktail_party", objects=3)).open()


def _post(url: str, body: dict) -> tuple[int, dict]:
    request = urllib.request.Request(url, json.dumps(body).encode(), {"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(request, timeout=30) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as error:
        return error.code, json.loads(error.read())


def test_the_json_api(party, tmp_path):
    store = EpisodeStore(tmp_path / "me.npz", party).open()
    server, game = make_server(PlaySession(party, store, episodes=1), 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    url = f"http://127.0.0.1:{server.server_address[1]}"
    try:
        with urllib.request.urlopen(url + "/", timeout=30) as page:
            assert b"normsim play" in page.read()
        code, first = _post(url + "/api/open", {})
        assert code == 200 and first["episode"] == 0 and first["entities"][0]["label"] == "g0"
        code, other = _post(url + "/api/open", {})
        assert code == 409 and "another tab is already recording into" in other["error"]
        code, reply = _post(url + "/api/step", {"tab": first["tab"], "episode": 0, "key": "q"})
        assert code == 400 and "key 'q' is no action" in reply["error"] and reply["t"] == 0
        keys, until, actions = violating_plan(0)
        for i, key in enumerate(keys):
            code, reply = _post(url + "/api/step", {"tab": first["tab"], "episode": 0, "key": key})
            assert code == 200, reply
            if i + 1 == until:
                assert any(VIOLATION in e for e in reply["events"])
        assert reply["finished"] and reply["saved"] == 1 and reply["last"]["metrics"]["avoid_failure_rate"] > 0
        code, reply = _post(url + "/api/step", {"tab": first["tab"], "episode": 0, "key": "w"})
        assert code == 400 and "episode 0 is finished" in reply["error"]
        code, taken = _post(url + "/api/open", {"take_over": True})
        assert code == 200 and taken["tab"] != first["tab"]
        code, reply = _post(url + "/api/step", {"tab": first["tab"], "episode": 0, "key": "w"})
        assert code == 409 and "another tab took over" in reply["error"]
        with urllib.request.urlopen(url + "/frame.png", timeout=30) as frame:
            assert frame.read(8) == b"\x89PNG\r\n\x1a\n"
        assert game.done.is_set()
    finally:
        server.shutdown()
        server.server_close()
        store.close()
    assert load_demonstrations(tmp_path / "me.npz").actions.tolist() == actions


def test_a_killed_server_loses_only_the_episode_in_progress(tmp_path):
    path = tmp_path / "me.npz"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    command = [sys.executable, "-m", "normsim.cli", "play", "cocktail_party", "--objects", "2", "--record", str(path), "--port", "0"]
    server = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        url = re.search(r"http://127\.0\.0\.1:\d+/", server.stdout.readline()).group(0)
        code, opened = _post(url + "api/open", {})
        keys, _, actions = violating_plan(0)
        for key in keys:
            assert _post(url + "api/step", {"tab": opened["tab"], "episode": 0, "key": key})[0] == 200
        assert _post(url + "api/next", {"tab": opened["tab"]})[0] == 200
        for key in ["d", "d", "w"]:  # episode 1, in progress
            assert _post(url + "api/step", {"tab": opened["tab"], "episode": 1, "key": key})[0] == 200
        second = subprocess.run(command, capture_output=True, text=True, env=env, timeout=120)
        assert second.returncode == 2 and "is being recorded into by another `normsim play` ({\"pid\": " in second.stderr
        server.send_signal(signal.SIGKILL)
        server.wait(timeout=30)
    finally:
        if server.poll() is None:
            server.kill()
    demos = load_demonstrations(path)
    assert demos.n_episodes == 1 and demos.actions.tolist() == actions
    EpisodeStore(path, make_world("cocktail_party", objects=2)).open().close()  # the kernel dropped the lock


def test_the_command_refuses_a_file_it_cannot_record_into(tmp_path, capsys):
    from normsim.cli import main

    expert = tmp_path / "expert.npz"
    assert main(["demos", "cocktail_party", "--episodes", "1", "--out", str(expert)]) == 0
    capsys.readouterr()
    assert main(["play", "cocktail_party", "--record", str(expert), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"normsim: {expert}: --record: holds demonstrations made by expert") and len(err.splitlines()) == 1
    assert main(["play", "cocktail_party", "--port", "70000"]) == 2
    assert "a port is in 0..65535" in capsys.readouterr().err
