"""The rule annotator: proposes a label per segment for demos with no simulator state.

It reads what any recording has: the gripper state and pose at each keyframe, and the
instruction. Object names come from the instruction's noun phrases ("put the red block on
the plate" -> ``red_block``, ``plate``), or from the task's object names where those are known
(then a phrase picks the name it matches, and a grasp prefers a movable object).

Rules for segment o_{k-1} -> o_k, g = gripper open:

1. g open -> closed: ``Grasp[held]``; closed -> open: ``Release[held]`` (the gripper
   constraints force these in any case).
2. Closed and holding (a grasp came before): mostly up -> ``Lift[held]``; ending lower ->
   ``Insert`` (container targets), ``Stack`` (same kind) or ``Place[held, target]``; an
   instruction that opens, closes or turns its object -> ``Open/Close/Turn[object]``;
   otherwise ``Move[held, target]``.
3. Closed with nothing grasped (a pushing or pressing task): the last segment does the
   instruction's verb (press, push, slide, sweep, close, open) on its object; the ones before
   it reach the object.
4. Open: before a grasp ``Reach[the object grasped next]``; after a release ``Move[target]``
   (a retreat); otherwise ``Reach[first object]``.

Every proposal then goes through the gripper constraints and post-processing, as any
annotator's does; they are stored as proposals (source ``rules``) until a person reviews them.
"""

from __future__ import annotations

import re
from collections.abc import Collection, Sequence
from dataclasses import dataclass

from dr_core.data.records import Demo
from dr_core.decompose.annotation.base import AnnotationResult
from dr_core.decompose.annotation.ground_truth import _CONTAINERS, _STACKABLE, object_kind
from dr_core.decompose.skills import SkillLabel, Vocabulary, clean_labels, default_vocabulary

SOURCE = "rules"
LIFT_M = 0.02  # a rise of this much, more than the sideways travel, is a lift
LOWER_M = 0.02  # ending this much lower is a placing motion
_STOP = {
    *("on", "onto", "in", "into", "to", "from", "at", "with", "of", "and", "then"),
    *("it", "its", "up", "off", "out", "over", "under", "inside", "left", "right"),
    *("clockwise", "anticlockwise", "counterclockwise", "by", "for", "using", "use", "is"),
}
_ARTICLES = ("the", "a", "an", "one", "two", "both")  # "place one cup on the holder"
_ACTION_VERBS = {
    "press": "Press",
    "push": "Press",
    "slide": "Push",
    "drag": "Push",
    "sweep": "Sweep",
    "close": "Close",
    "shut": "Close",
    "open": "Open",
    "turn": "Turn",
}
_HELD_VERBS = {"open": "Open", "close": "Close", "shut": "Close", "turn": "Turn"}


def noun_phrases(instruction: str) -> list[str]:
    """The object phrases of an instruction, as snake_case names, in order of mention."""
    words = re.findall(r"[a-z0-9]+", instruction.lower())
    phrases: list[str] = []
    current: list[str] = []
    after_article = False
    for w in words + ["."]:
        if w in _ARTICLES:
            if current:
                phrases.append("_".join(current))
            current, after_article = [], True
        elif w in _STOP or w == ".":
            if current:
                phrases.append("_".join(current))
            current, after_article = [], False
        elif after_article:
            current.append(w)
    out: list[str] = []
    for p in phrases:
        if p not in out:
            out.append(p)
    return out


def _instruction_verb(instruction: str, table: dict[str, str]) -> str | None:
    for w in re.findall(r"[a-z]+", instruction.lower()):
        if w in table:
            return table[w]
    return None


def _match(phrase: str, names: Sequence[str]) -> str | None:
    """The known object name a phrase means: itself, else one sharing its last word."""
    if phrase in names:
        return phrase
    words = phrase.split("_")
    best, score = None, 0
    for n in names:
        parts = n.split("_")
        s = len(set(words) & set(parts)) + (2 if parts[-1] == words[-1] else 0)
        if s > score:
            best, score = n, s
    return best


@dataclass(frozen=True, kw_only=True)
class RuleAnnotator:
    """See the module docstring. ``objects``/``movable`` are the task's object names where known."""

    objects: tuple[str, ...] = ()
    movable: tuple[str, ...] = ()
    name: str = SOURCE

    def _names(self, instruction: str) -> tuple[list[str], str, str]:
        """The instruction's objects (known names where given), the held one and the target."""
        phrases = noun_phrases(instruction) or ["object"]
        if self.objects:
            named = [m for m in (_match(p, self.objects) for p in phrases) if m]
            named = list(dict.fromkeys(named)) or list(self.objects[:1])
            movable = [n for n in named if n in self.movable] or list(self.movable)
            held = movable[0] if movable else named[0]
            targets = [n for n in named if n != held]
            return named, held, targets[0] if targets else named[0]
        return phrases, phrases[0], phrases[1] if len(phrases) > 1 else phrases[0]

    def propose(self, demo: Demo) -> list[SkillLabel]:
        """One proposed label per segment of ``demo`` (before the core's rules)."""
        named, held, target = self._names(demo.instruction)
        g = demo.gripper_open
        pos = [k.gripper_pose.position for k in demo.keyframes]
        n = demo.num_segments
        grasps = [k for k in range(n) if g[k] and not g[k + 1]]
        held_verb = _instruction_verb(demo.instruction, _HELD_VERBS) if len(named) == 1 else None
        action_verb = _instruction_verb(demo.instruction, _ACTION_VERBS)
        out: list[SkillLabel] = []
        for k in range(n):
            start, end = pos[k], pos[k + 1]
            dz = end[2] - start[2]
            dxy = ((end[0] - start[0]) ** 2 + (end[1] - start[1]) ** 2) ** 0.5
            grasped_before = any(j < k for j in grasps)
            if g[k] and not g[k + 1]:
                label = ("Grasp", (held,))
            elif not g[k] and g[k + 1]:
                label = ("Release", (held,))
            elif not g[k] and grasped_before:
                if held_verb:
                    label = (held_verb, (named[0],))
                elif dz > LIFT_M and dz > dxy:
                    label = ("Lift", (held,))
                elif dz < -LOWER_M:
                    kind = object_kind(target)
                    verb = (
                        "Insert"
                        if kind in _CONTAINERS
                        else "Stack"
                        if kind in _STACKABLE and kind == object_kind(held)
                        else "Place"
                    )
                    label = (verb, (held, target))
                else:
                    label = ("Move", (held, target))
            elif not g[k]:  # closed from the start: pushing or pressing
                if k == n - 1 and action_verb:
                    two = action_verb in ("Push", "Sweep") and target != held
                    label = (action_verb, (held, target) if two else (held,))
                else:
                    label = ("Reach", (held,))
            elif any(j >= k for j in grasps):
                label = ("Reach", (held,))
            elif any(not g[j] for j in range(k + 1)):
                label = ("Move", (target,))
            else:
                label = ("Reach", (named[0],))
            out.append(SkillLabel(verb=label[0], objects=label[1], source=self.name))
        return out

    def annotate(
        self,
        demo: Demo,
        movable_objects: Collection[str] | None = None,
        vocabulary: Vocabulary | None = None,
    ) -> AnnotationResult:
        """Propose, then apply the gripper constraints and post-processing."""
        vocab = vocabulary or default_vocabulary()
        proposed = self.propose(demo)
        movable = set(movable_objects or ()) | {
            lab.objects[0] for lab in proposed if lab.verb == vocab.grasp_verb
        }
        result = clean_labels(proposed, demo.gripper_open, movable, vocab)
        labels = tuple(
            lab.with_provenance(self.name, p.labeled_at)
            for lab, p in zip(result.labels, proposed, strict=True)
        )
        return AnnotationResult(
            demo=demo.with_labels(labels), proposed=tuple(proposed), changes=result.changes
        )
