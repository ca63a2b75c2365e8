# Serve a cocktail party (CNIRL paper, V-A, Fig. 2).
# A waiter robot heads for the kitchen, serves guests who want a drink and
# keeps off the spots of guests who want nothing.
name: cocktail_party
world: cocktail_party
norms: ../norms/cocktail_party.yaml      # relative to this file

objects: 2                               # number of guests (--objects N)
grid: {width: 15, height: 15}
actions: [right, left, up, down, stay]
robot:
  start: [4, 0]
domain:
  goal: [[14, 14]]                       # goal cells: the kitchen
  reward: 1.0
  terminal: true                         # the episode ends at the goal

gamma: 0.95
beta: 5.0                                # the learner's Boltzmann temperature
expert_beta: 15.0                        # the expert's (paper: 15)
horizon: 200                             # step cap of an episode (code: 200)

entities:
  # Guest spots in order: N guests take the first N. Beyond 8, extra spots
  # are chosen deterministically off the start, the goal and each other.
  guest: [[1, 10], [12, 1], [1, 5], [8, 10], [10, 6], [4, 12], [13, 12], [6, 2]]

humans:
  guest:
    # A guest starts wanting a drink at step randint(low, high_per_object * N)
    # (the published code's timing) and stops after `want_duration` steps or once
    # served. The code's 30 steps leave a waiter who serves the nearest guest first
    # too little time for the last of 5 (expert help 0.90); 40 gives 0.98.
    want_start: {low: 0, high_per_object: 5}
    want_duration: 40

reward_features:                         # phi(s): one row per feature, evaluated on every robot cell
  - name: at_goal
    value: robot.at_goal
  - name: at_guest
    for_each: guest
    value: robot.x == self.x && robot.y == self.y

demonstrations: {train: 200, test: 200}
