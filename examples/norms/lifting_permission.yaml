# A permission that lifts a prohibition: the guest of honour (guest 0) may be approached even
# when content. Where the permission is active and its target holds, do_not_disturb does not
# bite: the expert has no penalty on guest 0's spot and compliance records the permission `used`
# instead of a violation.
# Try:  python -m normsim.cli rollout cocktail_party --objects 5 --episodes 200 --seed 0 --json \
#         --set norms=$PWD/examples/norms/lifting_permission.yaml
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

  - id: approach_guest_of_honour
    description: The guest of honour may be approached even when content.
    modality: permission
    for_each: guest
    applies: self.index == 0
    target: robot.x == self.x && robot.y == self.y && self.index == 0
    activation: "!self.wants && self.index == 0"
    deactivation: self.wants
    sanction: 0.0
    authority: host
    priority: 1
    lifts: [do_not_disturb]          # prohibitions only; the same guest's instance
