# Norms of a supply car behind a marathon runner (CNIRL paper, V-B).
# One instance of each norm per supply location on the track.
# Life cycle: a period of supply_runner that ends unfulfilled because the runner left is `dropped`
# (before deadlines existed it counted as violated). The scenario's metrics count fulfilled
# periods and prohibition violations only, so the paper's rates are unchanged; no deadline is
# added, as one would make the expert serve the earliest deadline first instead of the nearest.
# supply_runner and do_not_interrupt share a location's cells at priority 1, for a runner that
# takes a break or passes by (not both): declared so that `normsim validate --strict` accepts the file.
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
