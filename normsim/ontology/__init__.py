"""The norm ontology: safe YAML norm and scenario files, checked CEL expressions, and validation."""
from normsim.ontology.expressions import (
    WORLDS,
    CompiledExpression,
    Vocabulary,
    WorldSchema,
    compile_expression,
    register_world,
)
from normsim.ontology.norms import Norm, NormSet, load_norms
from normsim.ontology.scenarios import RewardFeature, Scenario, load_scenario
from normsim.ontology.validate import main_validate, validate_paths
from normsim.files import write_atomic  # re-exported: its home is normsim.files
from normsim.ontology.yamlio import dump_yaml

__all__ = [
    "WORLDS",
    "CompiledExpression",
    "Norm",
    "NormSet",
    "RewardFeature",
    "Scenario",
    "Vocabulary",
    "WorldSchema",
    "compile_expression",
    "dump_yaml",
    "load_norms",
    "load_scenario",
    "main_validate",
    "register_world",
    "validate_paths",
    "write_atomic",
]
