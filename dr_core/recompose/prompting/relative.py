"""Object-relative actions: the ``relative`` prompt style, for small models.

An absolute action ``[ix, iy, iz, ...]`` asks the model to add a demo's offset to an object's
voxel, arithmetic a 135M model does not do. In the relative style a demo action's position is
written as its voxel offset from the skill's *reference*, the point the LLM-free recomposer
(:mod:`dr_core.recompose.predictors.retarget`) moves it relative to:

- the anchor object (the target of a two-object skill, else its object) where it stood before
  the segment;
- the previous action's position when the anchor is the object in the gripper (it moves with
  the gripper) or is not in the scene.

Orientation bins and the gripper stay absolute. The model writes one ``Skill: [dx, dy, dz,
iroll, ipitch, iyaw, gripper]`` line per plan skill, so it adapts offsets it has seen next to the
same skill, and :func:`absolute_actions` puts the positions back in the query's scene.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from dr_core.action_text import ActionGrammar
from dr_core.actions import ActionCodec
from dr_core.data.records import Demo, DiscreteAction
from dr_core.decompose.skills import SkillLabel
from dr_core.decompose.skills.label_rules import held_after
from dr_core.decompose.skills.labels import as_label
from dr_core.recompose.prompting.parser import ParseIssue, ParseResult, too_long

PREVIOUS = "previous"  # the reference of a held or missing anchor: the last action's position


@dataclass(frozen=True)
class RelativeStep:
    """One (skill, action) pair with the position as an offset from ``reference``."""

    skill: str
    action: tuple[int, ...]  # (dx, dy, dz, iroll, ipitch, iyaw, gripper)
    reference: str  # the anchor object's name, or PREVIOUS


def anchor_of(skill: SkillLabel, held: str | None) -> str | None:
    """The object a skill's action is placed relative to, or None when that object is in the
    gripper (the action then moves relative to the previous one)."""
    anchor = skill.objects[-1]
    return None if anchor == held else anchor


def _voxel(codec: ActionCodec, position: Sequence[float]) -> np.ndarray:
    return codec.voxelize(np.asarray(position, dtype=float)[None])[0]


def demo_steps(demo: Demo, codec: ActionCodec) -> tuple[RelativeStep, ...]:
    """A labelled demo's segments as relative steps (every segment needs a label and an action)."""
    steps = []
    held: str | None = None
    prev = _voxel(codec, demo.keyframes[0].gripper_pose.position)
    for k, kf in enumerate(demo.keyframes[1:], start=1):
        if kf.label is None or kf.action is None:
            raise ValueError(f"demo {demo.id!r}: segment {k} needs a skill label and an action")
        a = np.asarray(codec.reencode(kf.action), dtype=np.int64)
        anchor = anchor_of(kf.label, held)
        state = None
        if anchor is not None:
            state = demo.keyframes[k - 1].scene.get(anchor) or demo.keyframes[0].scene.get(anchor)
        if state is None:
            ref, name = prev, PREVIOUS
        else:
            ref, name = _voxel(codec, state.position), anchor
        steps.append(
            RelativeStep(
                skill=str(kf.label),
                action=tuple(int(v) for v in (*(a[:3] - ref), *a[3:])),
                reference=name,
            )
        )
        prev = a[:3]
        held = held_after(kf.label, held)
    return tuple(steps)


def absolute_actions(
    plan: Sequence[SkillLabel | str],
    relative: Sequence[Sequence[int]],
    scene: Mapping[str, Sequence[float]],
    start_position: Sequence[float],
    codec: ActionCodec,
) -> tuple[tuple[DiscreteAction, ...], tuple[str, ...]]:
    """The 7-int actions of relative ones for ``plan`` in the query scene (name -> position in
    metres), from the gripper at ``start_position``; and a note per step that had to fall back
    or be clipped."""
    out: list[DiscreteAction] = []
    notes: list[str] = []
    held: str | None = None
    prev = _voxel(codec, start_position)
    hi = codec.voxels - 1
    for j, (s, r) in enumerate(zip(plan, relative, strict=False)):
        skill = as_label(s) if isinstance(s, str) else s
        anchor = anchor_of(skill, held)
        if anchor is not None and anchor not in scene:
            notes.append(
                f"step {j + 1} {skill}: {anchor!r} is not in the scene; moved relative to the last action"
            )
            anchor = None
        ref = prev if anchor is None else _voxel(codec, scene[anchor])
        pos = ref + np.asarray(r[:3], dtype=np.int64)
        clipped = np.clip(pos, 0, hi)
        if np.any(clipped != pos):
            notes.append(f"step {j + 1} {skill}: target clipped into the workspace")
        out.append(tuple(int(v) for v in (*clipped, *r[3:])))  # type: ignore[arg-type]
        prev = clipped
        held = held_after(skill, held)
    return tuple(out), tuple(notes)


def step_line(skill: str, action: Sequence[int]) -> str:
    """``Grasp[cup]: [0, 0, 1, 0, 36, 18, 0]``: a demo line and a reply line alike."""
    return f"{skill}: [{', '.join(str(int(v)) for v in action)}]"


def longest_reply(plan: Sequence[SkillLabel | str], codec: ActionCodec) -> str:
    """The longest reply the relative grammar allows for ``plan``: every number at its widest.
    Its length in characters bounds the reply's tokens (a token is at least one character)."""
    bounds = ActionGrammar.for_steps(codec.upper).bounds
    widest = [lo for lo, _ in bounds[:3]] + [hi for _, hi in bounds[3:]]
    return "\n".join(step_line(str(s), widest) for s in plan)


@dataclass(frozen=True)
class ReplyLine:
    """One ``Label: [v, ...]`` line found in a reply (``body`` lacks the ']' when unclosed)."""

    start: int  # offsets of the match in the reply: from the line's start to the list's end
    end: int
    label: str
    body: str


_BLANKS = re.compile(r"[ \t]*")  # one greedy class from a fixed start: nothing to backtrack


def _skip_blanks(reply: str, i: int, end: int) -> int:
    return _BLANKS.match(reply, i, end).end()  # type: ignore[union-attr]


def _scan_line(reply: str, a: int, b: int) -> ReplyLine | None:
    """The ``Label: [...`` at the start of ``reply[a:b]`` (one line), or None.

    The grammar: a label of characters other than ':' and '[' (optionally one ``[...]`` group,
    as in ``Grasp[cup]``), blanks, ':', blanks, then a list up to its ']' or the next '['.
    Each step moves forward, so a line costs time linear in its length whatever its blanks.
    """
    colon, bracket = reply.find(":", a, b), reply.find("[", a, b)
    j = min((x for x in (colon, bracket) if x >= 0), default=-1)
    if j <= a:  # no ':' or '[', or nothing before it: no label
        return None
    if j == bracket:
        close = reply.find("]", j + 1, b)
        if close < 0:
            return None
        j = close + 1
    label_end = j
    j = _skip_blanks(reply, j, b)
    if j >= b or reply[j] != ":":
        return None
    j = _skip_blanks(reply, j + 1, b)
    if j >= b or reply[j] != "[":
        return None
    close, reopen = reply.find("]", j + 1, b), reply.find("[", j + 1, b)
    if close >= 0 and (reopen < 0 or close < reopen):
        stop = close + 1
    else:
        stop = reopen if reopen >= 0 else b
    return ReplyLine(start=a, end=stop, label=reply[a:label_end].strip(), body=reply[j:stop])


def reply_lines(reply: str) -> Iterator[ReplyLine]:
    """Every ``Label: [...]`` line of ``reply`` in order, at most one per line; linear time."""
    a = 0
    while a <= len(reply):
        nl = reply.find("\n", a)
        b = len(reply) if nl < 0 else nl
        line = _scan_line(reply, a, b)
        if line is not None:
            yield line
        a = b + 1


def parse_relative(reply: str, plan: Sequence[SkillLabel | str], codec: ActionCodec) -> ParseResult:
    """The relative actions of a ``Skill: [...]`` reply, one per plan skill in order, and a report
    of every line that is not one (the same issue kinds as :func:`~dr_core.recompose.prompting.parse_actions`,
    ``out_of_range`` naming the relative ranges). A reply over
    :data:`~dr_core.recompose.prompting.parser.MAX_REPLY_CHARS` is refused unread (``too_long``)."""
    refused = too_long(reply)
    if refused is not None:
        return ParseResult(reply=reply, actions=(), issues=(refused,))
    grammar = ActionGrammar.for_steps(codec.upper)
    want = [str(s) for s in plan]
    actions: list[DiscreteAction] = []
    issues: list[ParseIssue] = []
    for line in reply_lines(reply):
        span, text = (line.start, line.end), reply[line.start : line.end].strip()
        body = line.body
        if not body.endswith("]"):
            issues.append(
                ParseIssue(
                    kind="unclosed_list",
                    message=f"unclosed '[' (reply cut off?): {text[:60]!r}",
                    span=span,
                    text=text,
                )
            )
            continue
        label = line.label
        k = len(actions)
        if k < len(want) and label != want[k]:
            issues.append(
                ParseIssue(
                    kind="skill_label",
                    message=f"line {k + 1} is for {label!r}; the plan's skill {k + 1} is {want[k]!r}",
                    span=span,
                    text=text,
                )
            )
        read = grammar.read(body, quote=repr(text[:60]), offset=line.end - len(body))
        if isinstance(read, tuple):
            actions.append(read)  # type: ignore[arg-type]
        else:
            issues.append(ParseIssue(kind=read.kind, message=read.message, span=span, text=text))
    if not actions and not issues:
        issues.append(
            ParseIssue.of_reply(
                "no_list", f"no 'Skill: {grammar.field_list()}' line in the reply", reply, 200
            )
        )
    if len(actions) > len(want):
        issues.append(
            ParseIssue.of_reply(
                "too_many",
                f"{len(actions)} actions for a {len(want)}-skill plan; "
                f"dropped the last {len(actions) - len(want)}",
                reply,
            )
        )
        actions = actions[: len(want)]
    result = ParseResult(
        reply=reply, actions=tuple(actions), issues=tuple(sorted(issues, key=lambda i: i.span[0]))
    )
    return result.against_plan(len(want))
