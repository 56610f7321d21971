"""Instruction grounding of a plan's objects: the model proposes the skills, the words bind them.

A small planner copies an example's structure well but often binds it to the wrong scene
object: "put the knife on the chopping board" comes back as ``Grasp[chopping_board], ...,
Move[chopping_board, knife]``, and "put the red book on the bookshelf" grasps the blue book
the example happened to use. The instruction names the objects, so after decoding the plan's
objects are re-bound by two bijective swaps (a swap keeps the plan's structure intact):

- **held**: the first movable object the instruction names. If the plan grasps another
  object, the two names are swapped everywhere in the plan.

Then physical consistency: the Reach skills right before a Grasp reach the object grasped,
Lift/Release act on the object held, and a two-object skill moves the held object (``Move[plate,
cup]`` while holding the cup becomes ``Move[cup, plate]``). Last:

- **target**: the first other object the instruction names. If the plan's destination (the
  second object of its first two-object skill after the grasp) is another object, the two are
  swapped. Nothing is re-bound when the instruction
names no object, so a plan over an unnamed object (``close the drawer`` -> the handle) is
kept as the model wrote it.
"""

from __future__ import annotations

import re
from collections.abc import Collection, Sequence
from dataclasses import dataclass

from dr_core.decompose.skills.labels import SkillLabel


def _words(text: str) -> list[str]:
    return re.findall(r"[a-z0-9]+", text.lower())


def named_objects(objects: Collection[str], instruction: str) -> list[str]:
    """The scene objects the instruction names, in the order it names them.

    A name is found as its whole phrase (``red_block`` as "red block"), else when all its
    words occur ("the red colored dish rack" names ``red_rack``), else by its last word alone
    when no other object ends in that word ("the base" names ``phone_base``)."""
    words = _words(instruction)
    text = " " + " ".join(words) + " "
    heads: dict[str, int] = {}
    for name in objects:
        parts = _words(name)
        if parts:
            heads[parts[-1]] = heads.get(parts[-1], 0) + 1
    found: list[tuple[int, int, str]] = []
    for name in objects:
        parts = _words(name)
        if not parts:
            continue
        at = text.find(" " + " ".join(parts) + " ")
        if at >= 0:
            found.append((at, 0, name))
        elif all(p in words for p in parts):
            found.append((text.find(" " + parts[-1] + " "), 1, name))
        elif heads[parts[-1]] == 1 and parts[-1] in words:
            found.append((text.find(" " + parts[-1] + " "), 2, name))
    # An object named inside a longer name ("umbrella" in "umbrella stand") keeps its own first
    # mention; ties at one position go to the exact phrase.
    return [n for _, _, n in sorted(found)]


@dataclass(frozen=True)
class Grounding:
    """The re-bound plan and what changed, for the decision trace."""

    labels: tuple[SkillLabel, ...]
    changes: tuple[str, ...]  # e.g. "held: chopping_board <-> knife (named by the instruction)"


def _swap(labels: Sequence[SkillLabel], a: str, b: str) -> list[SkillLabel]:
    def sub(o: str) -> str:
        return b if o == a else a if o == b else o

    return [
        SkillLabel(verb=lab.verb, objects=tuple(sub(o) for o in lab.objects), source=lab.source)
        for lab in labels
    ]


def ground_plan(
    labels: Sequence[SkillLabel],
    instruction: str,
    objects: Collection[str],
    movable_objects: Collection[str] = (),
    *,
    grasp_verb: str = "Grasp",
    release_verb: str = "Release",
    lift_verb: str = "Lift",
    reach_verb: str = "Reach",
) -> Grounding:
    """Re-bind ``labels`` to the objects ``instruction`` names (see the module docstring)."""
    out = list(labels)
    changes: list[str] = []
    named = named_objects(objects, instruction)
    movable = set(movable_objects)
    held = next((o for o in named if o in movable), None)
    grasps = [i for i, lab in enumerate(out) if lab.verb == grasp_verb and lab.objects]
    if held is not None and grasps:
        planned = out[grasps[0]].objects[0]
        if planned != held:
            out = _swap(out, planned, held)
            changes.append(f"held: {planned} <-> {held} (named by the instruction)")
    # Physical consistency: you reach what you then grasp; Lift and Release act on what is held.
    fixed: list[SkillLabel] = []
    held_now: str | None = None
    for i, lab in enumerate(out):
        new = lab
        if lab.verb == reach_verb and len(lab.objects) == 1:
            nxt = next((x for x in out[i + 1 :] if x.verb != reach_verb), None)
            if (
                nxt is not None
                and nxt.verb == grasp_verb
                and nxt.objects
                and nxt.objects[0] != lab.objects[0]
            ):
                new = SkillLabel(verb=lab.verb, objects=(nxt.objects[0],), source=lab.source)
        elif lab.verb == grasp_verb and lab.objects:
            held_now = lab.objects[0]
        elif lab.verb in (lift_verb, release_verb) and held_now and lab.objects != (held_now,):
            new = SkillLabel(verb=lab.verb, objects=(held_now,), source=lab.source)
        elif held_now and len(lab.objects) == 2 and lab.objects[1] == held_now:
            # Move[plate, cup] while holding the cup: the held object is the one moved.
            new = SkillLabel(verb=lab.verb, objects=(held_now, lab.objects[0]), source=lab.source)
        if new is not lab:
            changes.append(f"step {i + 1}: {lab} -> {new} (acts on the object grasped)")
        if lab.verb == release_verb:
            held_now = None
        fixed.append(new)
    out = fixed
    holding = out[grasps[0]].objects[0] if grasps else None
    target = next((o for o in named if o != holding), None)
    if target is not None and holding is not None:
        after = [lab for lab in out[grasps[0] :] if len(lab.objects) == 2]
        planned = after[0].objects[1] if after else None
        if planned is not None and planned not in (target, holding):
            out = _swap(out, planned, target)
            changes.append(f"target: {planned} <-> {target} (named by the instruction)")
    return Grounding(labels=tuple(out), changes=tuple(changes))
