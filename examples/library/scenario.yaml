# A library, rebuilt from issue #23's description (written from README alone, as a first-time user would):
# a 12 x 8 room, 3 shelves that need a book returned, N readers (scripted agents) whose `studying` status
# changes, a prohibition on the 3 x 3 square round a studying reader (sanction 10), an emergency door kept clear.
name: library
description: A library robot returns books to shelves, keeps its distance from studying readers and the door clear.
norms: norms.yaml

objects: 3                               # readers (--objects N)
grid: {width: 12, height: 8}
actions: [right, left, up, down, stay]
robot:
  start: [0, 0]                          # the returns trolley
domain:
  goal: [[11, 7]]                        # the front desk, where the round ends
  reward: 1.0
  terminal: true

gamma: 0.95
beta: 5.0
expert_beta: 15.0
horizon: 150

params:
  start_studying: 0.5                    # a reader studies at the start
  focus_probability: 0.05                # per step, a reader who is not studying starts
  break_probability: 0.04                # per step, a studying reader takes a break

entities:
  shelf:
    description: A shelf; it may be missing a book that the robot carries.
    count: 3
    cells: [[3, 6], [8, 6], [10, 2]]
    status:
      needs_book: {type: bool, context: true, initial: {bernoulli: 0.7}, description: a book of this shelf is on the trolley}
    rules:
      - when: robot.x == self.x && robot.y == self.y
        set: {needs_book: false}
    display:
      - {when: self.needs_book, status: needs a book, color: "#9467bd"}
      - {status: full, color: "#8c564b"}

  reader:
    description: A reader at a table, studying or not.
    cells: [[5, 3], [2, 3], [8, 4], [1, 6], [10, 5]]
    beyond_listed: free
    agent: true
    status:
      studying: {type: bool, context: true, initial: {bernoulli: params.start_studying}, description: studying now}
    actions: [relax, study, take_break]
    policy:
      - when: "!self.studying"
        probability: params.focus_probability
        action: study
      - when: self.studying
        probability: params.break_probability
        action: take_break
      - action: relax
    rules:
      - set: {studying: "action == 'study' || (self.studying && action != 'take_break')"}
    display:
      - {when: self.studying, status: studying, color: "#3f51b5"}
      - {status: relaxing, color: "#80deea"}

  emergency_door:
    description: The emergency exit, which must stay clear.
    count: 1
    cells: [[6, 0]]
    display:
      - {status: emergency door, color: "#d32f2f"}

metrics:
  help_rate:
    norm: return_book
    count: fulfilled
    per: period
    better: higher
    description: books returned to their shelf, of all books to return
  avoid_failure_rate:
    norm: let_study
    count: violated
    per: entity
    better: lower
    description: studying readers the robot came within one cell of, of all readers who studied
  door_blocked_rate:
    norm: keep_door_clear
    count: violated
    per: entity
    better: lower
    description: episodes in which the robot stood in the emergency door

reward_features:
  - name: at_goal
    value: robot.at_goal
  - name: at_shelf
    for_each: shelf
    value: robot.x == self.x && robot.y == self.y
  - name: near_reader
    for_each: reader
    value: robot.x - self.x <= 1 && self.x - robot.x <= 1 && robot.y - self.y <= 1 && self.y - robot.y <= 1
  - name: at_door
    for_each: emergency_door
    value: robot.x == self.x && robot.y == self.y

demonstrations: {train: 200, test: 200}
