# The cocktail party's norms plus a new one: the guest of honour is served first.
# Try it on any party:  normsim rollout cocktail_party --objects 5 --set norms=$PWD/examples/norms/guest_of_honour.yaml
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

  # New. When several obligations are active the expert keeps the one of highest
  # priority (then the nearest guest), so priority 2 puts guest 0 ahead of the others.
  # `applies` zeroes the reward on every other guest, but does not stop an instance from
  # switching on: the activation must name the guest too, or guests 1..N-1 would get an
  # active priority-2 obligation with nothing to gain, and never be served.
  - id: serve_guest_of_honour
    description: The guest of honour (guest 0) is served before anyone else who is waiting.
    modality: obligation
    for_each: guest
    applies: self.index == 0
    target: robot.x == self.x && robot.y == self.y
    activation: self.wants && self.index == 0
    deactivation: "!self.wants || self.index != 0"
    sanction: 3.0
    authority: host
    priority: 2
