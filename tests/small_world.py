"""A small copy of the cocktail party (6 x 6 grid, 1 guest by default) for tests that train or fuzz.

``write_small_party(folder)`` writes ``folder/scenarios/small_party.yaml`` and
``folder/norms/small_party.yaml`` (the shipped norms) and returns the scenario's path.
The shipped files stay untouched; the pair works anywhere, like any copied pair.
"""
from __future__ import annotations

import shutil
from pathlib import Path

from paths import ROOT


SMALL_PARTY = """\
# The cocktail party on a 6 x 6 grid: fast enough to train in a test.
name: small_party
norms: ../norms/small_party.yaml
objects: 1
grid: {width: 6, height: 6}
actions: [right, left, up, down, stay]
robot:
  start: [0, 0]
domain:
  goal: [[5, 5]]
  reward: 1.0
  terminal: true
gamma: 0.9
beta: 5.0
expert_beta: 15.0
horizon: 25
params:
  want_start_per_guest: 3
  want_duration: 10
entities:
  guest:
    cells: [[1, 4], [4, 1], [2, 2], [4, 3]]
    agent: true
    status:
      want_start: {type: int, initial: {uniform_int: [0, "params.want_start_per_guest * N"]}}
      wants: {type: bool, context: true, initial: "self.want_start == 0"}
      served: {type: bool}
    actions: [content, ask]
    policy:
      - when: "!self.served && t + 1 >= self.want_start && t + 1 < self.want_start + params.want_duration"
        action: ask
      - action: content
    rules:
      - when: robot.x == self.x && robot.y == self.y && self.wants
        set: {served: true}
      - set: {wants: "action == 'ask' && !self.served"}
    display:
      - {when: self.wants, status: wants}
      - {when: self.served, status: served}
      - {status: content}
metrics:
  help_rate: {norm: serve_guest, count: fulfilled, per: period, better: higher, description: requests served}
  avoid_failure_rate: {norm: do_not_disturb, count: violated, per: entity, better: lower, description: guests disturbed}
reward_features:
  - name: at_goal
    value: robot.at_goal
  - name: at_guest
    for_each: guest
    value: robot.x == self.x && robot.y == self.y
demonstrations: {train: 20, test: 20}
"""


def write_small_party(folder: Path, text: str = SMALL_PARTY, norms: str | None = None) -> Path:
    """The scenario/norm pair in ``folder``; ``norms`` replaces the shipped party norms' text."""
    (folder / "scenarios").mkdir(parents=True, exist_ok=True)
    (folder / "norms").mkdir(parents=True, exist_ok=True)
    if norms is None:
        shutil.copy(ROOT / "norms" / "cocktail_party.yaml", folder / "norms" / "small_party.yaml")
    else:
        (folder / "norms" / "small_party.yaml").write_text(norms, encoding="utf-8")
    path = folder / "scenarios" / "small_party.yaml"
    path.write_text(text, encoding="utf-8")
    return path
