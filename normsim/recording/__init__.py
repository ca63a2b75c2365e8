"""Demonstrations by people: trajectories logged elsewhere (``importing``) and a person driving the
robot (``session``: the game, used by the browser page ``web`` and the text view ``terminal``)."""
