# Deadlines: a request not served within 15 steps is violated, even if the guest still waits.
# Without `deadline` a period that ends unserved is only `dropped` (NPL's "inactive").
# Try:  python -m normsim.cli rollout cocktail_party --objects 5 --episodes 200 --seed 0 --json \
#         --set norms=$PWD/examples/norms/deadline.yaml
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
    deadline: 15                    # steps from activation; a CEL int also works (params.want_duration)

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
