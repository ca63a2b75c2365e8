# A station concourse: a delivery robot brings parcels to the kiosks that order them
# while commuters walk back and forth across the hall. The robot must keep out of a
# walking commuter's way: its norm follows where each commuter *is*, step by step.
# Written in YAML only: no Python file names it.
name: concourse
description: A delivery robot serves kiosks across a concourse and keeps out of the walking commuters' way.
norms: ../norms/concourse.yaml

objects: 2                               # number of commuters (--objects N)
grid: {width: 10, height: 9}
actions: [right, left, up, down, stay]
robot:
  start: [0, 0]                          # the parcel room
domain:
  goal: [[9, 0]]                         # the lift, where the round ends
  reward: 1.0
  terminal: true

gamma: 0.9
beta: 5.0
expert_beta: 15.0
horizon: 60

params:
  stagger: 3                             # commuter i sets off at step stagger * i ...
  order_window: 12                       # a kiosk orders at step randint(0, order_window) ...
  order_duration: 30                     # ... and cancels after this many steps

entities:
  commuter:
    description: A commuter who walks back and forth along its lane of the concourse.
    # Lanes: the first N of these rows, each walked from its left end (x 0) to the right end and back.
    cells: [[0, 2], [0, 6], [0, 4], [0, 3], [0, 5], [0, 1], [0, 7]]
    status:
      x: {type: int, description: "where along its lane it is (moves)"}
      y: {type: int, description: "its lane (constant here)"}
      heading: {type: int, initial: 1, description: "+1 walking right, -1 walking left"}
      set_off: {type: int, initial: params.stagger * self.index, description: the step it sets off}
      walking: {type: bool, context: true, description: "on its way (it never stops once it set off)"}
    rules:                                 # each step after the robot moved
      - when: self.walking
        set: {x: self.x + self.heading}
      - when: self.walking && (self.x + self.heading < 0 || self.x + self.heading > grid.width - 1)
        set: {heading: -self.heading}      # turn at the end of the lane (never off the grid)
      - when: "!self.walking && t + 1 >= self.set_off"
        set: {walking: true}
    display:
      - {when: self.walking, status: walking, color: "#ff9800"}
      - {status: waiting, color: "#bdbdbd"}

  kiosk:
    description: A kiosk on the far side of the concourse that orders a parcel once.
    count: 2
    cells: [[2, 8], [7, 8]]
    status:
      order_at: {type: int, initial: {uniform_int: [0, params.order_window]}, description: when it orders (hidden)}
      ordered: {type: bool, context: true, description: waits for its parcel now}
      served: {type: bool, description: the robot brought it}
    rules:
      - when: robot.x == self.x && robot.y == self.y && self.ordered
        set: {served: true}
      - set: {ordered: "!self.served && t + 1 >= self.order_at && t + 1 < self.order_at + params.order_duration"}
    display:
      - {when: self.ordered, status: ordered, color: "#ffffff"}
      - {when: self.served, status: served, color: "#2ca02c"}
      - {status: kiosk, color: "#80deea"}

metrics:
  help_rate:
    norm: serve_kiosk
    count: fulfilled
    per: period
    better: higher
    description: orders the robot delivered in time, of all orders
  avoid_failure_rate:
    norm: give_way
    count: violated
    per: entity
    better: lower
    description: walking commuters the robot came within one cell of (after a step, whoever moved), of all commuters who walked

reward_features:
  - name: at_goal
    value: robot.at_goal
  - name: at_kiosk
    for_each: kiosk
    value: robot.x == self.x && robot.y == self.y
  - name: near_commuter                  # give_way's target: 1 within a cell of the commuter, 0.5 up to three cells along its lane
    for_each: commuter
    value: >-
      robot.x - self.x <= 1 && self.x - robot.x <= 1 && robot.y - self.y <= 1 && self.y - robot.y <= 1 ? 1.0 :
      (robot.x - self.x <= 3 && self.x - robot.x <= 3 && robot.y - self.y <= 1 && self.y - robot.y <= 1 ? 0.5 : 0.0)

demonstrations: {train: 200, test: 200}
