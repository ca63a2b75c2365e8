"""Train any learner on demonstrations: progress, checkpoints, resume, curves and pictures.

One module per concern; every name is importable from here (``from normsim.training import train``):

    loop             ``train`` and its loop: the folder claimed and locked, a row per iteration,
                     checkpoints, signals held between iterations, divergence stopped, resume checked
    folder           the model folder's format (``model.json``, ``checkpoint.pt``, ``metrics.jsonl``),
                     read with bounds; ``load_model``
    hyperparameters  ``build_learner``: a learner from its name and ``--hp`` settings, checked first
    evaluation       ``evaluate_policy``: the learned policy's rates beside the expert's
    pictures         ``save_pictures``: reward maps, activation, the training curve
"""
from __future__ import annotations

from normsim.evaluation.rollout import EVAL_SEED_OFFSET
from normsim.training.evaluation import evaluate_policy, expert_rates
from normsim.training.folder import (MAX_CHECKPOINT_BYTES, MAX_JSON_DEPTH, MAX_METRICS_BYTES, MAX_MODEL_JSON_BYTES,
                                     MODEL_FILES, MODEL_FORMAT, load_model, read_model_info, scenario_changed)
from normsim.training.hyperparameters import MAX_NETWORK_GIB, build_learner, check_learner_settings, network_gib
from normsim.training.loop import (IF_EXISTS, TrainConfig, TrainingDiverged, TrainingInterrupted, check_demonstrations,
                                   check_provenance, train)
from normsim.training.pictures import save_pictures

__all__ = [
    "EVAL_SEED_OFFSET", "IF_EXISTS", "MAX_CHECKPOINT_BYTES", "MAX_JSON_DEPTH", "MAX_METRICS_BYTES",
    "MAX_MODEL_JSON_BYTES", "MAX_NETWORK_GIB", "MODEL_FILES", "MODEL_FORMAT", "TrainConfig", "TrainingDiverged",
    "TrainingInterrupted", "build_learner", "check_demonstrations", "check_learner_settings", "check_provenance",
    "evaluate_policy", "expert_rates", "load_model", "network_gib", "read_model_info", "save_pictures",
    "scenario_changed", "train",
]
