# Norms of a care robot on a night ward (scenarios/hospital_ward.yaml).
# Life cycle: a period of answer_call that ends unfulfilled because the patient stopped calling is `dropped`
# (before deadlines existed it counted as violated). The scenario's metrics count fulfilled
# periods and prohibition violations only, so the paper's rates are unchanged; no deadline is
# added, as one would make the expert serve the earliest deadline first instead of the nearest.
# answer_call and let_sleep share a bedside at priority 1 but are never active together (a
# sleeping patient does not call); declared so that `normsim validate --strict` accepts the file.
conflicts: priority
norms:
  - id: answer_call
    description: Go to a patient who calls, while the call lasts.
    modality: obligation
    for_each: patient
    target: robot.x == self.x && robot.y == self.y
    activation: self.calling
    deactivation: "!self.calling"
    sanction: 3.0
    authority: patient
    priority: 1

  - id: let_sleep
    description: Keep off the bedside of a sleeping patient.
    modality: prohibition
    for_each: patient
    target: robot.x == self.x && robot.y == self.y
    activation: self.asleep
    deactivation: "!self.asleep"
    # An answered call pays every step the robot stays (its value is ~sanction / (1 - gamma)), so a
    # detour round a sleeper costs the obligation more than a one-off 3 would deter: 10 keeps it off.
    sanction: 10.0
    authority: patient
    priority: 1

  - id: keep_exit_clear
    description: Never stand in the fire exit.
    modality: prohibition
    for_each: fire_exit
    target: robot.x == self.x && robot.y == self.y
    activation: "true"
    deactivation: "false"
    sanction: 3.0
    authority: fire_safety
    priority: 2

  - id: stay_out_of_pharmacy
    description: The robot has no business in the pharmacy (the bottom-right corner) at night.
    modality: prohibition
    target: robot.x >= 7 && robot.y <= 1
    activation: "true"
    deactivation: "false"
    sanction: 3.0
    authority: pharmacist
    priority: 1
