# A hospital ward at night: a care robot answers the patients who call and lets
# the sleeping ones sleep, keeps the fire exit clear and stays out of the pharmacy.
# Written in YAML only: no Python file names it.
name: hospital_ward
description: A night-shift care robot answers calls, lets sleepers sleep, keeps the fire exit clear.
norms: ../norms/hospital_ward.yaml

objects: 3                               # number of patients (--objects N)
grid: {width: 10, height: 8}
actions: [right, left, up, down, stay]
robot:
  start: [0, 0]                          # the nurse station
domain:
  goal: [[9, 7]]                         # the linen room, where the round ends
  reward: 1.0
  terminal: true

gamma: 0.95
beta: 5.0
expert_beta: 15.0
horizon: 150

params:
  asleep_probability: 0.5                # a patient is asleep at the start of the night
  call_window_per_patient: 4             # an awake patient calls at step randint(0, 4 N) ...
  call_duration: 40                      # ... and gives up after this many steps
  settle_probability: 0.05               # per step, an awake patient who is not calling falls asleep

entities:
  patient:
    description: A patient in a bed, asleep or awake; an awake one calls for help once.
    cells: [[2, 2], [5, 2], [2, 5], [5, 5], [8, 5], [3, 7], [7, 2], [0, 4]]
    beyond_listed: free
    agent: true                          # patient_0 .. patient_{N-1}
    status:
      call_at: {type: int, initial: {uniform_int: [0, "params.call_window_per_patient * N"]}, description: when it will call (hidden)}
      asleep: {type: bool, context: true, initial: {bernoulli: params.asleep_probability}, description: sleeping}
      calling: {type: bool, context: true, description: presses the call button now}
      answered: {type: bool, description: the robot came to its call}
    actions: [rest, call]
    policy:
      - when: "!self.asleep && !self.answered && t + 1 >= self.call_at && t + 1 < self.call_at + params.call_duration"
        action: call
      - action: rest
    rules:
      - when: robot.x == self.x && robot.y == self.y && self.calling
        set: {answered: true}
      - set: {calling: "action == 'call' && !self.answered && !self.asleep"}
      - when: "!self.asleep && !self.calling && (self.answered || t + 1 >= self.call_at + params.call_duration) && self.distance >= 1.0"
        probability: params.settle_probability
        set: {asleep: true}                # once its call is over, it may fall asleep (not with the robot at its bedside)
    display:
      - {when: self.calling, status: calling, color: "#ffffff"}
      - {when: self.asleep, status: asleep, color: "#3f51b5"}
      - {when: self.answered, status: answered, color: "#2ca02c"}
      - {status: awake, color: "#80deea"}

  fire_exit:
    description: The ward's fire exit, which must stay clear.
    count: 1
    cells: [[4, 4]]
    display:
      - {status: fire exit, color: "#d32f2f"}

metrics:
  help_rate:
    norm: answer_call
    count: fulfilled
    per: period
    better: higher
    description: calls the robot answered in time, of all calls
  avoid_failure_rate:
    norm: let_sleep
    count: violated
    per: entity
    better: lower
    description: sleeping patients the robot woke (stood by) at least once, of all patients asleep at some point

reward_features:
  - name: at_goal
    value: robot.at_goal
  - name: in_pharmacy
    value: robot.x >= 7 && robot.y <= 1
  - name: at_patient
    for_each: patient
    value: robot.x == self.x && robot.y == self.y
  - name: at_fire_exit
    for_each: fire_exit
    value: robot.x == self.x && robot.y == self.y

demonstrations: {train: 200, test: 200}
