# Norms of a supply car behind a marathon runner (CNIRL paper, V-B).
# One instance of each norm per supply location on the track.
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
