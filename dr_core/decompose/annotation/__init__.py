"""Segment annotators: the interface, the ground-truth (simulator-state) and VLM annotators, and
the rules every annotator's labels go through."""

from dr_core.decompose.annotation.base import AnnotationResult, Annotator, SegmentQuery, annotate_demo
from dr_core.decompose.annotation.ground_truth import GroundTruthAnnotator, annotate_with_ground_truth
from dr_core.decompose.annotation.vlm import VLMAnnotator

__all__ = [
    "AnnotationResult",
    "Annotator",
    "GroundTruthAnnotator",
    "SegmentQuery",
    "VLMAnnotator",
    "annotate_demo",
    "annotate_with_ground_truth",
]
