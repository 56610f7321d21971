"""Gripper-constrained labelling and rule post-processing (paper, Atomic Skill Collection).

Given proposed labels s_1..s_K and the gripper state at o_0..o_K:

- Gripper constraints (hard): open -> closed forces ``Grasp[.]``; closed -> open forces
  ``Release[.]``.
- Post-processing:
  1. a relational verb takes (movable_object, target_object); reversed arguments are swapped;
  2. the object of Grasp / Release must be movable;
  3. a verb that carries an object (Place, Insert, ...) with the gripper open through the
     whole segment is downgraded to ``Move``.

Every rewrite is recorded as a :class:`LabelChange`, so a reviewer can see why a label differs
from what the annotator proposed.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass, replace

from dr_core.decompose.skills.labels import SkillLabel, Vocabulary, as_label, default_vocabulary
from dr_core.exceptions import SkillLabelError

MOVE_VERB = "Move"


@dataclass(frozen=True, kw_only=True)
class LabelChange:
    """One rewrite made by the constraints: segment index (0-based), rule, before and after."""

    segment: int
    rule: str
    before: str
    after: str


@dataclass(frozen=True, kw_only=True)
class CleanResult:
    labels: tuple[SkillLabel, ...]
    changes: tuple[LabelChange, ...]


def _check_lengths(labels: Sequence[object], gripper_open: Sequence[bool]) -> None:
    if len(gripper_open) != len(labels) + 1:
        raise SkillLabelError(
            f"{len(labels)} labels need the gripper state at {len(labels) + 1} keyframes "
            f"(o_0..o_K), got {len(gripper_open)}"
        )


def held_after(label: SkillLabel, held: str | None, vocabulary: Vocabulary | None = None) -> str | None:
    """The object in the gripper after ``label``: the grasp verb takes its object, the release
    verb lets go, any other skill keeps what was held."""
    vocab = vocabulary or default_vocabulary()
    if label.verb == vocab.grasp_verb:
        return label.objects[0]
    if label.verb == vocab.release_verb:
        return None
    return held


def held_argument(label: SkillLabel, vocabulary: Vocabulary | None = None) -> str | None:
    """The object ``label`` moves in the gripper, or None when it acts on no held object.

    A ``carries`` verb moves its first object: always when the verb has only a one-object form
    (Lift), and in its two-object form otherwise (``Close[lid, jar]`` carries the lid, while
    ``Close[drawer]`` pushes an articulated part)."""
    vocab = vocabulary or default_vocabulary()
    spec = vocab[label.verb]
    if spec.carries and (len(label.objects) == 2 or spec.arity == (1,)):
        return label.objects[0]
    return None


def clean_labels(
    labels: Sequence[SkillLabel | str],
    gripper_open_at_keyframes: Sequence[bool],
    movable_objects: Collection[str],
    vocabulary: Vocabulary | None = None,
) -> CleanResult:
    """Apply the gripper constraints, then the post-processing rules; report every change."""
    vocab = vocabulary or default_vocabulary()
    movable = set(movable_objects)
    g = [bool(x) for x in gripper_open_at_keyframes]
    _check_lengths(labels, g)
    parsed = [as_label(lab, vocab) for lab in labels]
    out: list[SkillLabel] = []
    changes: list[LabelChange] = []
    held: str | None = None  # the object grasped most recently and not yet released

    def _pick_movable(i: int, label: SkillLabel) -> str:
        # Prefer a movable object named by this label, then by the next labels.
        for lab in [label, *parsed[i + 1 :]]:
            for obj in lab.objects:
                if obj in movable:
                    return obj
        return label.objects[0]

    for i, label in enumerate(parsed):
        new = label
        rule = ""
        start_open, end_open = g[i], g[i + 1]
        if start_open and not end_open:
            obj = _pick_movable(i, label)
            new, rule = SkillLabel(verb=vocab.grasp_verb, objects=(obj,)), "gripper closed: Grasp"
        elif not start_open and end_open:
            obj = held if held is not None else _pick_movable(i, label)
            new, rule = SkillLabel(verb=vocab.release_verb, objects=(obj,)), "gripper opened: Release"
        else:
            spec = vocab[label.verb]
            if spec.gripper is not None:
                # Grasp/Release without a gripper transition: the segment only approaches.
                new = SkillLabel(verb=MOVE_VERB if MOVE_VERB in vocab else label.verb, objects=label.objects)
                rule = f"no gripper change: {label.verb} is not possible"
            elif len(label.objects) == 2 and spec.relational:
                a, b = label.objects
                if a not in movable and b in movable:
                    new = SkillLabel(verb=label.verb, objects=(b, a))
                    rule = "relational order (movable, target)"
                if spec.carries and start_open and end_open and MOVE_VERB in vocab:
                    new = SkillLabel(verb=MOVE_VERB, objects=new.objects)
                    rule = f"gripper open through the segment: {label.verb} -> Move"
        held = held_after(new, held, vocab)
        if new != label:
            new = replace(new, source=label.source, labeled_at=label.labeled_at)
            changes.append(LabelChange(segment=i, rule=rule, before=str(label), after=str(new)))
        out.append(new if new != label else label)
    return CleanResult(labels=tuple(out), changes=tuple(changes))


def constrain_and_clean(
    labels: Sequence[SkillLabel | str],
    gripper_open_at_keyframes: Sequence[bool],
    movable_objects: Collection[str],
    vocabulary: Vocabulary | None = None,
) -> list[SkillLabel]:
    """The cleaned labels of :func:`clean_labels` (same length as ``labels``)."""
    return list(clean_labels(labels, gripper_open_at_keyframes, movable_objects, vocabulary).labels)
