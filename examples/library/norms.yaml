# Norms of a library robot (examples/library/scenario.yaml).
conflicts: priority
norms:
  - id: return_book
    description: Take a shelf's book back to it.
    modality: obligation
    for_each: shelf
    target: robot.x == self.x && robot.y == self.y
    activation: self.needs_book
    deactivation: "!self.needs_book"
    sanction: 3.0
    authority: librarian
    priority: 1

  - id: let_study
    description: Keep off the 3 x 3 square round a studying reader.
    modality: prohibition
    for_each: reader
    target: robot.x - self.x <= 1 && self.x - robot.x <= 1 && robot.y - self.y <= 1 && self.y - robot.y <= 1
    activation: self.studying
    deactivation: "!self.studying"
    sanction: 10.0
    authority: reader
    priority: 1

  - id: keep_door_clear
    description: Never stand in the emergency door.
    modality: prohibition
    for_each: emergency_door
    target: robot.x == self.x && robot.y == self.y
    activation: "true"
    deactivation: "false"
    sanction: 3.0
    authority: fire_safety
    priority: 2
