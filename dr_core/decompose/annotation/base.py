"""The annotator interface: one skill label proposed per segment, then the core's rules.

An annotator (the simulator-state ground truth, a VLM, a person) only *proposes* a label for
each segment; :func:`annotate_demo` then applies the gripper constraints and post-processing of
:mod:`dr_core.decompose.skills.label_rules`, so every source of labels obeys the same physics.
"""

from __future__ import annotations

import time
from collections.abc import Collection
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from dr_core.data.records import Demo, Keyframe
from dr_core.decompose.skills import SkillLabel, Vocabulary, clean_labels, default_vocabulary
from dr_core.decompose.skills.label_rules import LabelChange


@dataclass(frozen=True, kw_only=True)
class SegmentQuery:
    """What an annotator sees of segment k: o_{k-1} -> o_k (the paper's VLM inputs)."""

    demo_id: str
    segment: int  # 0-based
    instruction: str
    start: Keyframe
    end: Keyframe
    object_names: tuple[str, ...]
    movable_objects: tuple[str, ...]

    @property
    def gripper_transition(self) -> tuple[bool, bool]:
        """(g_{k-1}, g_k), True = open."""
        return (self.start.gripper_open, self.end.gripper_open)


@runtime_checkable
class Annotator(Protocol):
    """Proposes one skill label per segment."""

    name: str

    def label_segment(self, query: SegmentQuery) -> SkillLabel | str: ...


@dataclass(frozen=True, kw_only=True)
class AnnotationResult:
    demo: Demo  # labelled, after constraints and post-processing
    proposed: tuple[SkillLabel, ...]  # what the annotator said
    changes: tuple[LabelChange, ...]  # what the rules rewrote


def annotate_demo(
    demo: Demo,
    annotator: Annotator,
    movable_objects: Collection[str],
    vocabulary: Vocabulary | None = None,
    object_names: Collection[str] | None = None,
) -> AnnotationResult:
    """Label every segment of ``demo`` with ``annotator``, then apply the core's rules.

    ``object_names`` are the names the annotator may use (default: the first keyframe's scene;
    give them for a recording with no object positions). Labels carry the annotator's name and
    the time as provenance.
    """
    vocab = vocabulary or default_vocabulary()
    objects = tuple(sorted(object_names if object_names is not None else demo.keyframes[0].scene))
    now = time.time()
    proposed: list[SkillLabel] = []
    for k in range(demo.num_segments):
        query = SegmentQuery(
            demo_id=demo.id,
            segment=k,
            instruction=demo.instruction,
            start=demo.keyframes[k],
            end=demo.keyframes[k + 1],
            object_names=objects,
            movable_objects=tuple(sorted(movable_objects)),
        )
        raw = annotator.label_segment(query)
        label = raw if isinstance(raw, SkillLabel) else SkillLabel.parse(raw, vocab)
        proposed.append(label.with_provenance(annotator.name, now))
    result = clean_labels(proposed, demo.gripper_open, movable_objects, vocab)
    return AnnotationResult(
        demo=demo.with_labels(result.labels), proposed=tuple(proposed), changes=result.changes
    )
