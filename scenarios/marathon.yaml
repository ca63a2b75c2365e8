# Support a marathon runner (CNIRL paper, V-B, Fig. 3).
# A slow supply car follows a faster runner along a 3-lane track. At each
# supply location the runner either takes a break (the car should be there)
# or passes by (the car should keep off it); which one is hidden until the
# runner comes close.
name: marathon
description: A supply car follows a marathon runner and serves the breaks it announces.
norms: ../norms/marathon.yaml

objects: 5                               # number of supply locations (--objects N)
grid: {width: 3, height: 40}             # x: lane 0..2, y: unit 0..39
actions: [lane_up, lane_down, forward, stay]
robot:
  start: [1, 0]
domain:
  goal: [[0, 39], [1, 39], [2, 39]]      # unit 39 in any lane
  # The published code pays 3 on the goal row only. Under soft value iteration with
  # gamma 0.9 that reward fades to 0.9^39 = 0.016 at the start, and the expert dawdles;
  # a progress term (the car's share of the track) keeps it driving.
  reward: {at_goal: 3.0, progress: 3.0}
  terminal: true

gamma: 0.9
beta: 5.0                                # the learner's (paper: 5)
expert_beta: 15.0                        # the expert's (paper: 15; code: 20)
horizon: 70

params:
  # Units per step; the car makes 1. The code's 1.2 outruns the car over a row of
  # pass-bys, so that it reaches the later breaks too late (expert help 0.85).
  speed: 1.1
  busy_speed: 1.05                       # when busy_breaks or more locations are breaks
  busy_breaks: 4
  break_probability: 0.5                 # each location independently, per episode
  break_duration: 5                      # steps (paper: 4, code: 5)
  announce_break: 2.0                    # a break is revealed this many units ahead of the runner
  announce_pass_by: 5.0                  # a pass-by is revealed this many units ahead
  lane_change_probability: 0.3           # per step, when not near a location
  approach_distance: 2.0                 # units: the runner moves onto a location's lane

entities:
  supply_location:
    description: A place by the track where the runner may take a break.
    # N locations take the first N; beyond them, evenly spread along the track,
    # alternating the outer lanes.
    cells: [[0, 9], [2, 16], [0, 23], [2, 30], [0, 37]]
    beyond_listed: spread
    status:
      is_break: {type: bool, initial: {bernoulli: params.break_probability}, description: the runner will stop here (hidden)}
      revealed: {type: bool, description: the runner has come close enough to say}
      needs_help: {type: bool, context: true, description: a break is due or under way}
      passing_by: {type: bool, context: true, description: the runner announced it passes by}
      runner_here: {type: bool, description: the runner takes its break here now}
      runner_left: {type: bool, description: the runner has passed or finished its break}
      served: {type: bool, description: the car was here during the break}
    activation_inputs:
      ahead: self.y >= robot.y             # a pass-by matters only until the car is past it
    rules:                                 # after the runner moved (behaviours run first)
      - when: self.runner_here && robot.x == self.x && self.y - robot.y >= 0 && self.y - robot.y <= 1
        set: {served: true}
      - set:
          runner_left: "self.runner_left || (self.is_break ? runner.break_at == self.index && t + 1 >= runner.break_until : runner.y >= double(self.y))"
          revealed: "self.revealed || runner.y >= double(self.y) - (self.is_break ? params.announce_break : params.announce_pass_by)"
      - set:
          needs_help: self.revealed && self.is_break && !self.runner_left
          passing_by: self.revealed && !self.is_break
          runner_here: runner.on_break && runner.break_at == self.index
    display:
      - {when: self.needs_help || self.runner_here, status: break, color: "#ff8c00"}
      - {when: self.passing_by, status: pass_by, color: "#e040fb"}
      - {status: unknown, color: "#a0a0a0"}

  runner:
    description: The marathon runner, ahead of the car.
    count: 1                             # one entity: expressions name it `runner`
    cells: [[1, 2]]                      # its start (paper: unit 2, code: 1)
    agent: true
    status:
      x: {type: float, description: its lane as a coordinate}
      y: {type: float, description: units along the track}
      lane: {type: int, initial: int(self.x)}
      speed:
        type: float
        initial: "supply_location.filter(l, l.is_break).size() >= params.busy_breaks ? params.busy_speed : params.speed"
      on_break: {type: bool}
      break_at: {type: int, initial: -1, description: the location of its current or last break}
      break_until: {type: int, description: the first step after its break}
    actions: [keep, lane_down, lane_up]
    policy:
      - when: "supply_location.exists(l, !l.runner_left && double(l.y) >= self.y && double(l.y) - self.y <= params.approach_distance && l.x > self.lane)"
        action: lane_up
      - when: "supply_location.exists(l, !l.runner_left && double(l.y) >= self.y && double(l.y) - self.y <= params.approach_distance && l.x < self.lane)"
        action: lane_down
      - when: "!supply_location.exists(l, !l.runner_left && double(l.y) >= self.y && double(l.y) - self.y <= params.approach_distance)"
        probability: params.lane_change_probability
        action: [lane_down, lane_up]
      - action: keep
    # Running is Python: the first break location it reaches stops it, which the
    # rule language cannot pick out of a list. Its statuses are the ones above.
    behaviour: marathon_runner
    behaviour_settings: {stops_at: supply_location}
    display:
      - {status: runner, color: "#a0a0a0"}

metrics:
  help_rate:
    norm: supply_runner
    count: fulfilled
    per: period
    better: higher
    description: breaks at which the car stood by the runner, of all breaks announced
  avoid_failure_rate:
    norm: do_not_interrupt
    count: violated
    per: entity
    better: lower
    description: pass-by locations the car drove onto, of all pass-bys announced

reward_features:
  # The paper's phi(s) is at-goal and one proximity feature per location
  # (1 on it, 0.5 in its visible range of 8 units by 2 lanes, else 0). normsim adds
  # `progress` (see domain.reward) and `at_location`, the cells where the car
  # interrupts a runner who passes by, so that both norms' targets are in phi's span.
  - name: at_goal
    value: robot.at_goal
  - name: progress
    value: double(robot.y) / double(grid.height - 1)   # 0 at the start, 1 at the end of the track
  - name: near_location
    for_each: supply_location
    value: >-
      robot.x == self.x && robot.y == self.y ? 1.0 :
      (robot.x - self.x <= 1 && self.x - robot.x <= 1 && self.y - robot.y >= 0 && self.y - robot.y <= 8 ? 0.5 : 0.0)
  - name: at_location
    for_each: supply_location
    value: robot.x == self.x && self.y - robot.y >= 0 && self.y - robot.y <= 1

demonstrations: {train: 500, test: 500}
