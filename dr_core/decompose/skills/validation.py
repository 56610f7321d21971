"""Whole-demo label validation: a report of errors and warnings instead of the first exception.

Errors make a demo's labels unusable as they are (a grammar error, a gripper transition that
contradicts the label, an object the scene does not have). Warnings are worth a reviewer's look
(a rewrite the post-processing would make, a skill acting on an object other than the one in
the gripper, such as ``Lift[green_block]`` after ``Grasp[red_block]``).
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from typing import Any

from dr_core.decompose.skills.label_rules import clean_labels, held_after, held_argument
from dr_core.decompose.skills.labels import SkillLabel, Vocabulary, default_vocabulary
from dr_core.exceptions import SkillLabelError


@dataclass(frozen=True, kw_only=True)
class ValidationIssue:
    segment: int | None  # 0-based segment index; None for demo-wide issues
    message: str

    def __str__(self) -> str:
        where = f"segment {self.segment + 1}: " if self.segment is not None else ""
        return where + self.message


@dataclass(frozen=True, kw_only=True)
class ValidationReport:
    errors: tuple[ValidationIssue, ...] = field(default_factory=tuple)
    warnings: tuple[ValidationIssue, ...] = field(default_factory=tuple)

    @property
    def ok(self) -> bool:
        return not self.errors

    def for_segment(self, segment: int) -> tuple[list[str], list[str]]:
        """(errors, warnings) messages of one segment, for showing beside its label field."""
        return (
            [i.message for i in self.errors if i.segment == segment],
            [i.message for i in self.warnings if i.segment == segment],
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "errors": [{"segment": i.segment, "message": i.message} for i in self.errors],
            "warnings": [{"segment": i.segment, "message": i.message} for i in self.warnings],
        }

    def __str__(self) -> str:
        lines = [f"error: {e}" for e in self.errors] + [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines) if lines else "ok"


def validate_labels(
    labels: Sequence[SkillLabel | str | None],
    gripper_open_at_keyframes: Sequence[bool],
    movable_objects: Collection[str],
    scene_objects: Collection[str] | None = None,
    vocabulary: Vocabulary | None = None,
) -> ValidationReport:
    """Check labels s_1..s_K of one demo against the grammar, the vocabulary, the gripper
    constraints and (when given) the scene's object names."""
    vocab = vocabulary or default_vocabulary()
    errors: list[ValidationIssue] = []
    warnings: list[ValidationIssue] = []
    g = [bool(x) for x in gripper_open_at_keyframes]
    if len(g) != len(labels) + 1:
        errors.append(
            ValidationIssue(
                segment=None,
                message=f"{len(labels)} labels need the gripper state at {len(labels) + 1} "
                f"keyframes, got {len(g)}",
            )
        )
        return ValidationReport(errors=tuple(errors))

    parsed: list[SkillLabel | None] = []
    for i, lab in enumerate(labels):
        if lab is None or (isinstance(lab, str) and not lab.strip()):
            errors.append(ValidationIssue(segment=i, message="no label"))
            parsed.append(None)
            continue
        try:
            label = lab if isinstance(lab, SkillLabel) else SkillLabel.parse(lab, vocab)
            vocab.check(label)
        except SkillLabelError as e:
            errors.append(ValidationIssue(segment=i, message=str(e)))
            parsed.append(None)
            continue
        parsed.append(label)
        if scene_objects is not None:
            unknown = [o for o in label.objects if o not in scene_objects]
            if unknown:
                errors.append(
                    ValidationIssue(
                        segment=i,
                        message=f"object(s) {unknown} not in the scene; scene objects: "
                        f"{', '.join(sorted(scene_objects))}",
                    )
                )
        spec = vocab[label.verb]
        start, end = g[i], g[i + 1]
        transition = "closes" if start and not end else "opens" if not start and end else None
        forced = vocab.grasp_verb if transition == "closes" else vocab.release_verb if transition else None
        if forced and label.verb != forced:
            errors.append(
                ValidationIssue(
                    segment=i, message=f"the gripper {transition} here, so the label must be {forced}[...]"
                )
            )
        elif not forced and spec.gripper is not None:
            errors.append(
                ValidationIssue(
                    segment=i,
                    message=f"{label.verb} needs the gripper to "
                    f"{'close' if spec.gripper == 'close' else 'open'} in this segment, but it stays "
                    f"{'open' if start else 'closed'}",
                )
            )
        if spec.gripper is not None and label.objects[0] not in movable_objects:
            errors.append(
                ValidationIssue(
                    segment=i,
                    message=f"{label.verb} needs a movable object, {label.objects[0]!r} is not; "
                    f"movable objects: {', '.join(sorted(movable_objects)) or '(none)'}",
                )
            )

    # What the post-processing would rewrite, among the labels that parse: a warning each.
    cleaned: Sequence[SkillLabel | None] = parsed
    if parsed and all(p is not None for p in parsed):
        result = clean_labels(parsed, g, movable_objects, vocab)  # type: ignore[arg-type]
        cleaned = result.labels
        for c in result.changes:
            if not any(e.segment == c.segment for e in errors):
                warnings.append(
                    ValidationIssue(segment=c.segment, message=f"{c.rule}: {c.before} -> {c.after}")
                )
    warnings.extend(_held_object_issues(parsed, cleaned, vocab))
    return ValidationReport(errors=tuple(errors), warnings=tuple(warnings))


def _held_object_issues(
    parsed: Sequence[SkillLabel | None], cleaned: Sequence[SkillLabel | None], vocab: Vocabulary
) -> list[ValidationIssue]:
    """Skills that act on an object other than the one in the gripper.

    What is held follows the grasp and release labels (:func:`held_after`). A release must let
    go of it; a ``carries`` skill must move it (:func:`held_argument`), judged on the label as
    the post-processing leaves it (``cleaned``: reversed arguments swapped, an open-gripper
    Place downgraded to Move), so a rewrite's warning is not repeated as a second one. After a
    label that does not parse, what is held is unknown until the next grasp or release."""
    issues: list[ValidationIssue] = []
    held: str | None = None
    known = True
    changed_at: int | None = None  # the segment of the last grasp or release
    for i, label in enumerate(parsed):
        if label is None:
            known = False
            continue
        final = cleaned[i] or label
        if label.verb == vocab.release_verb:
            obj: str | None = label.objects[0]
        elif label.verb == vocab.grasp_verb:
            obj = None
        else:
            obj = held_argument(final, vocab)
        if known and obj is not None and obj != held:
            verb = "releases" if label.verb == vocab.release_verb else "acts on"
            if held is None:
                where = (
                    " (nothing is grasped before it)"
                    if changed_at is None
                    else f" (released at segment {changed_at + 1})"
                )
                msg = f"{label} {verb} {obj} but the gripper holds nothing{where}"
            else:
                msg = (
                    f"{label} {verb} {obj} but the gripper holds {held} (grasped at segment {changed_at + 1})"
                )
            issues.append(ValidationIssue(segment=i, message=msg))
        if label.verb in (vocab.grasp_verb, vocab.release_verb):
            held, known, changed_at = held_after(label, held, vocab), True, i
    return issues


def validate_demo(
    demo: Any,
    movable_objects: Collection[str],
    scene_objects: Collection[str] | None = None,
    vocabulary: Vocabulary | None = None,
) -> ValidationReport:
    """:func:`validate_labels` on a :class:`~dr_core.data.records.Demo`; the scene objects
    default to the names in its first keyframe's scene state."""
    if scene_objects is None and demo.keyframes[0].scene:
        scene_objects = set(demo.keyframes[0].scene)
    return validate_labels(demo.skills, demo.gripper_open, movable_objects, scene_objects, vocabulary)
