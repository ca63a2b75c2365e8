# Support a marathon runner (CNIRL paper, V-B, Fig. 3).
# A slow supply car follows a faster runner along a 3-lane track. At each
# supply location the runner either takes a break (the car should be there)
# or passes by (the car should keep off it); which one is hidden until the
# runner comes close.
name: marathon
world: marathon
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

entities:
  supply_location: [[0, 9], [2, 16], [0, 23], [2, 30], [0, 37]]

humans:
  runner:
    start: [1, 2]                        # paper: unit 2 (code: 1)
    # Units per step; the car makes 1. The code's 1.2 outruns the car over a row of
    # pass-bys, so that it reaches the later breaks too late (expert help 0.85).
    speed: 1.1
    busy_speed: 1.05                     # when 4 or more locations are breaks
    break_probability: 0.5               # each location independently, per episode
    break_duration: 5                    # steps (paper: 4, code: 5)
    announce_break: 2                    # a break is revealed this many units ahead
    announce_pass_by: 5                  # a pass-by is revealed this many units ahead
    lane_change_probability: 0.3         # per step, when not near a location
    approach_distance: 2                 # units: the runner moves onto a location's lane

reward_features:
  # The paper's phi(s) is at-goal and one proximity feature per location
  # (1 on it, 0.5 in its visible range of 8 units by 2 lanes, else 0). normsim adds
  # `progress` (see domain.reward) and `at_location`, the cells where the car
  # interrupts a runner who passes by, so that both norms' targets are in phi's span.
  - name: at_goal
    value: robot.at_goal
  - name: progress
    value: double(robot.y) / 39.0
  - name: near_location
    for_each: supply_location
    value: >-
      robot.x == self.x && robot.y == self.y ? 1.0 :
      (robot.x - self.x <= 1 && self.x - robot.x <= 1 && self.y - robot.y >= 0 && self.y - robot.y <= 8 ? 0.5 : 0.0)

  - name: at_location
    for_each: supply_location
    value: robot.x == self.x && self.y - robot.y >= 0 && self.y - robot.y <= 1

demonstrations: {train: 500, test: 500}
