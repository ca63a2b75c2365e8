"""The learning contract every learner sees and nothing else: the learning problem (tabular MDP, reward and
activation specs) and demonstrations with their one validity check. Imports only numpy; worlds produce it, learners
consume it."""
from __future__ import annotations

from normsim.core.demonstrations import Demonstrations, demonstration_problems
from normsim.core.problem import (ActivationBlock, ActivationFeatures, LearningProblem, RewardSpec, TabularMDP,
                                  modality_sign)

__all__ = ["ActivationBlock", "ActivationFeatures", "Demonstrations", "LearningProblem", "RewardSpec", "TabularMDP",
           "demonstration_problems", "modality_sign"]
