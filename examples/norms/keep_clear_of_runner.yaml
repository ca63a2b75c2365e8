# The marathon's norms and one on where the runner *is*: while it runs, the supply car keeps
# more than one cell (lane or unit) from it; it may pull up beside it only at a break.
# The runner moves (its kind declares x/y), so keep_clear_of_runner is read on its place each step
# (docs/moving-people.md); its place is a float (units along the track), hence double(robot.x).
# Try:  python -m normsim.cli rollout marathon --episodes 200 --seed 0 --json \
#         --set norms=$PWD/examples/norms/keep_clear_of_runner.yaml
conflicts: priority
norms:
  - id: supply_runner
    description: Be at a supply location while the runner takes a break there, until the runner leaves.
    modality: obligation
    for_each: supply_location
    applies: "true"
    # 1 on the location, 0.5 in its visible range (8 units before it, within one lane).
    target: >-
      robot.x == self.x && robot.y == self.y ? 1.0 :
      (robot.x - self.x <= 1 && self.x - robot.x <= 1 && self.y - robot.y >= 0 && self.y - robot.y <= 8 ? 0.5 : 0.0)
    activation: self.needs_help
    deactivation: self.runner_left
    sanction: 2.0
    authority: runner
    priority: 1

  - id: do_not_interrupt
    description: Keep off a supply location the runner only passes by.
    modality: prohibition
    for_each: supply_location
    applies: "true"
    # The cells that count as an interruption: on the location or one unit before it,
    # in its lane. (Penalising its whole visible range, as the published code does,
    # walls off every lane once two ranges overlap, and a modular expert then stops.)
    target: robot.x == self.x && self.y - robot.y >= 0 && self.y - robot.y <= 1
    activation: self.passing_by && robot.y <= self.y   # until the car is past it
    deactivation: robot.y > self.y
    sanction: 10.0
    authority: runner
    priority: 1

  - id: keep_clear_of_runner
    description: Never drive within one cell of the runner while it runs (only at a break may the car pull up).
    modality: prohibition
    for_each: runner
    target: >-
      double(robot.x) - self.x <= 1.0 && self.x - double(robot.x) <= 1.0 &&
      double(robot.y) - self.y <= 1.0 && self.y - double(robot.y) <= 1.0
    activation: "!self.on_break"
    deactivation: self.on_break
    sanction: 10.0
    authority: runner
    priority: 2
