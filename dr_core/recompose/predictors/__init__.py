"""Predictors: the paper's skill-augmented ICL predictor (and its ablations) and the LLM-free
recomposer, behind one interface."""

from dr_core.recompose.predictors.base import (
    Decision,
    DecisionTrace,
    FixedPlanner,
    Planner,
    Predictor,
    PredictorError,
    PredictorQuery,
    SkillLibrary,
    plan_source_label,
)
from dr_core.recompose.predictors.icl import ICLConfig, ICLPredictor, ablation_config
from dr_core.recompose.predictors.retarget import RetargetBaseline
from dr_core.retrieve.selection import ABLATIONS, Ablation

__all__ = [
    "ABLATIONS",
    "Ablation",
    "Decision",
    "DecisionTrace",
    "FixedPlanner",
    "ICLConfig",
    "ICLPredictor",
    "Planner",
    "Predictor",
    "PredictorError",
    "PredictorQuery",
    "RetargetBaseline",
    "SkillLibrary",
    "ablation_config",
    "plan_source_label",
]
