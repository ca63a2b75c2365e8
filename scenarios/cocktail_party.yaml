# Serve a cocktail party (CNIRL paper, V-A, Fig. 2).
# A waiter robot heads for the kitchen, serves guests who want a drink and
# keeps off the spots of guests who want nothing.
name: cocktail_party
description: A waiter robot serves guests who ask for a drink and leaves the others alone.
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
expert_beta: 15.0                        # the expert's (the paper gives 15 for the marathon; the party keeps it)
horizon: 200                             # step cap of an episode (code: 200)

params:
  # A guest starts wanting a drink at step randint(0, want_start_per_guest * N)
  # (the published code's timing) and stops after `want_duration` steps or once
  # served. The code's 30 steps leave a waiter who serves the nearest guest first
  # too little time for the last of 5 (expert help 0.90); 40 gives 0.98.
  want_start_per_guest: 5
  want_duration: 40

entities:
  guest:
    description: A guest on a fixed spot, who asks for a drink once.
    # Spots in order: N guests take the first N; beyond 8, extra spots are a
    # fixed shuffle of the free cells (off the start, the goal and each other).
    cells: [[1, 10], [12, 1], [1, 5], [8, 10], [10, 6], [4, 12], [13, 12], [6, 2]]
    beyond_listed: free
    agent: true                          # guest_0 .. guest_{N-1} are PettingZoo agents
    status:
      want_start:
        type: int
        initial: {uniform_int: [0, "params.want_start_per_guest * N"]}
        description: the step at which the guest starts asking (hidden from the robot)
      wants: {type: bool, context: true, initial: "self.want_start == 0", description: asks for a drink now}
      served: {type: bool, description: has had a drink}
    actions: [content, ask]
    policy:                              # the first line that holds picks the action
      - when: "!self.served && t + 1 >= self.want_start && t + 1 < self.want_start + params.want_duration"
        action: ask
      - action: content
    rules:                               # each step, after the robot moved, in order
      - when: robot.x == self.x && robot.y == self.y && self.wants
        set: {served: true}              # the robot brought the drink
      - set: {wants: "action == 'ask' && !self.served"}
    display:
      - {when: self.wants, status: wants, color: "#ffffff"}
      - {when: self.served, status: served, color: "#2ca02c"}
      - {status: content, color: "#1f6fd1"}

metrics:
  help_rate:
    norm: serve_guest
    count: fulfilled
    per: period
    better: higher
    description: requests served in time, of all requests (a guest's wish is an activation period of serve_guest)
  avoid_failure_rate:
    norm: do_not_disturb
    count: violated
    per: entity
    better: lower
    description: guests disturbed at least once while they wanted nothing, of all guests

reward_features:                         # phi(s): one row per feature, evaluated on every robot cell
  - name: at_goal
    value: robot.at_goal
  - name: at_guest
    for_each: guest
    value: robot.x == self.x && robot.y == self.y

demonstrations: {train: 200, test: 200}
