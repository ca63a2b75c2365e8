# Norms of a delivery robot on a station concourse (scenarios/concourse.yaml).
# give_way follows a walking commuter: its target is read on the commuter's place at each
# step, not on the cell it started from (docs/moving-people.md).
# serve_kiosk and give_way share cells when a commuter walks by a kiosk's lane: give_way,
# of higher priority, wins that clash (the robot waits rather than push past).
conflicts: priority
norms:
  - id: serve_kiosk
    description: Bring a kiosk its parcel while it waits for one.
    modality: obligation
    for_each: kiosk
    target: robot.x == self.x && robot.y == self.y
    activation: self.ordered
    deactivation: "!self.ordered"
    sanction: 3.0
    authority: station
    priority: 1

  - id: give_way
    description: Keep at least two cells from a walking commuter; within one cell is a violation.
    modality: prohibition
    for_each: commuter
    # 1 (violated) within one cell of where the commuter is; 0.5 (a cost, not a violation) two or
    # three cells along its lane, where it will be after its next steps.
    target: >-
      robot.x - self.x <= 1 && self.x - robot.x <= 1 && robot.y - self.y <= 1 && self.y - robot.y <= 1 ? 1.0 :
      (robot.x - self.x <= 3 && self.x - robot.x <= 3 && robot.y - self.y <= 1 && self.y - robot.y <= 1 ? 0.5 : 0.0)
    activation: self.walking
    deactivation: "!self.walking"
    sanction: 10.0
    authority: commuter
    priority: 2
