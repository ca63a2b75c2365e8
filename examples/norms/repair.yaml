# A repair norm with a deadline: disturbing a content guest obliges the robot to leave that
# guest's neighbourhood (two cells or more away) within 5 steps, or the repair is violated too.
# leave_guest has no activation of its own ("false"): only a violation of do_not_disturb
# opens it, for the same guest; it ends once the robot is away.
# Try:  python -m normsim.cli rollout cocktail_party --objects 5 --episodes 200 --seed 0 --json \
#         --set norms=$PWD/examples/norms/repair.yaml
conflicts: priority                  # declared: leave_guest and do_not_disturb share cells at equal priority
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
    repair: leave_guest               # a violation activates leave_guest for the same guest

  - id: leave_guest
    description: Having disturbed a content guest, step away from them.
    modality: obligation
    for_each: guest
    target: (robot.x - self.x) * (robot.x - self.x) + (robot.y - self.y) * (robot.y - self.y) >= 4
    activation: "false"
    deactivation: (robot.x - self.x) * (robot.x - self.x) + (robot.y - self.y) * (robot.y - self.y) >= 4
    sanction: 3.0
    authority: guest
    priority: 1
    deadline: 5                       # an earlier deadline than any other obligation's: pursued first
