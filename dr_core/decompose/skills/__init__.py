"""Atomic skill labels: grammar, vocabulary, gripper constraints and validation."""

from dr_core.decompose.skills.label_rules import CleanResult, LabelChange, clean_labels, constrain_and_clean
from dr_core.decompose.skills.labels import (
    SkillLabel,
    VerbSpec,
    Vocabulary,
    as_label,
    default_vocabulary,
    format_plan,
    parse_plan,
)
from dr_core.decompose.skills.validation import (
    ValidationIssue,
    ValidationReport,
    validate_demo,
    validate_labels,
)

__all__ = [
    "CleanResult",
    "LabelChange",
    "SkillLabel",
    "ValidationIssue",
    "ValidationReport",
    "VerbSpec",
    "Vocabulary",
    "as_label",
    "clean_labels",
    "constrain_and_clean",
    "default_vocabulary",
    "format_plan",
    "parse_plan",
    "validate_demo",
    "validate_labels",
]
