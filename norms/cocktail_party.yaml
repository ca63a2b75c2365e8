# Norms of a waiter robot at a cocktail party (CNIRL paper, V-A).
# Each norm binds to every guest: N guests give N instances of each norm,
# and every instance has its own reward function.
# Life cycle: a period of serve_guest that ends unfulfilled because the guest stopped asking is `dropped`
# (before deadlines existed it counted as violated). The scenario's metrics count fulfilled
# periods and prohibition violations only, so the paper's rates are unchanged; no deadline is
# added, as one would make the expert serve the earliest deadline first instead of the nearest.
norms:
  - id: serve_guest
    description: Bring a drink to a guest who asks for one.
    modality: obligation
    for_each: guest
    applies: "true"
    target: robot.x == self.x && robot.y == self.y
    activation: self.wants
    deactivation: "!self.wants"
    sanction: 3.0
    authority: host
    priority: 1

  - id: do_not_disturb
    description: Keep off the spot of a guest who wants nothing.
    modality: prohibition
    for_each: guest
    applies: "true"
    target: robot.x == self.x && robot.y == self.y
    activation: "!self.wants"
    deactivation: self.wants
    sanction: 3.0
    authority: guest
    priority: 1
