"""The norm ontology: safe YAML norm and scenario files, checked CEL expressions, and validation."""
from normsim.ontology.expressions import CompiledExpression, Vocabulary, compile_expression
from normsim.ontology.norms import Norm, NormSet, load_norms
from normsim.ontology.scenarios import RewardFeature, Scenario, load_scenario
from normsim.files import write_atomic  # re-exported: its home is normsim.files
from normsim.ontology.yamlio import dump_yaml

__all__ = [
    "CompiledExpression",
    "Norm",
    "NormSet",
    "RewardFeature",
    "Scenario",
    "Vocabulary",
    "compile_expression",
    "dump_yaml",
    "load_norms",
    "load_scenario",
    "write_atomic",
]
