"""The ground-truth annotator: labels each segment from the simulator state in its keyframes.

It reads only what a stored :class:`~dr_core.data.records.Keyframe` holds (the gripper pose and
state, the named object poses), so it can re-label a stored library. Object kinds come from
the suite's naming (``red_block``, ``drawer_handle``, ``box_lid``: the last word is the kind).

Rules, in order, for segment o_{k-1} -> o_k:

1. Gripper open -> closed: ``Grasp[nearest movable object]``; closed -> open:
   ``Release[nearest movable object]`` (the core's constraints then name the held one).
2. An articulated part moved: drawer slid out / in (its distance from the cabinet) ->
   ``Open[drawer]`` / ``Close[drawer]``; a hinged panel (``*_lid``, ``*_door``, ``*_seat``
   that is not movable) turned against its base body -> ``Open`` / ``Close[panel]``; a button
   went down -> ``Press[button]``; a tap or knob rotated -> ``Turn[...]``.
3. An object moved with the closed gripper and sits between the pads (it is carried): mostly
   up -> ``Lift[obj]``; mostly down
   onto a target -> ``Insert`` (bin, drawer), ``Stack`` (block, cup) or ``Place`` (anything
   else) ``[obj, target]``; otherwise ``Move[obj, target]``, the target being the object
   nearest to where the carried one ends.
   An object held off-centre (a ring by one side) counts as carried when it follows the
   gripper exactly.
4. An object moved without being carried, the fingers closed: ``Push[obj, target]`` (or
   ``Push[obj]``); onto a dustpan it is ``Sweep``. With open fingers a moving object is one
   settling after its release, not a push.
5. Nothing moved: the gripper rose away from where it was -> ``Move[nearest fixed object]``
   (a retreat); otherwise ``Reach[object nearest to where the gripper ends]``.

:func:`dr_core.decompose.annotation.base.annotate_demo` then applies the gripper constraints and
post-processing of :mod:`dr_core.decompose.skills.label_rules`.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass

import numpy as np

from dr_core.data.records import Demo, ObjectState
from dr_core.decompose.annotation.base import AnnotationResult, SegmentQuery, annotate_demo
from dr_core.decompose.skills.labels import SkillLabel

_CONTAINERS = {"bin", "drawer", "box", "sorter", "safe", "socket", "stand", "peg"}
_HINGED = {"lid", "door", "seat"}  # panels on a hinge, judged by their angle to the base body
_TURNED = {"tap", "knob"}
_SWEPT_ONTO = {"dustpan"}
_STACKABLE = {"block", "cup"}
_FIXED_KINDS = {
    *("plate", "bin", "target", "cabinet", "box", "drawer", "button", "tap", "lid", "door", "seat", "knob")
}


def object_kind(name: str) -> str:
    """``red_block`` -> ``block``, ``drawer_handle`` -> ``handle``, ``tap`` -> ``tap``."""
    return name.rsplit("_", 1)[-1].split("-")[0]


def _angle_deg(q1: tuple[float, ...] | None, q2: tuple[float, ...] | None) -> float:
    if q1 is None or q2 is None:
        return 0.0
    d = abs(float(np.dot(q1, q2)))
    return float(np.degrees(2 * np.arccos(min(1.0, d))))


@dataclass(frozen=True, kw_only=True)
class GroundTruthThresholds:
    """Distances in metres, angles in degrees."""

    moved: float = 0.012  # an object displaced this much has moved
    carried: float = 0.02  # carried: its displacement matches the gripper's within this
    held_xy: float = 0.025  # ... and it sits this close under the gripper (pushed ones don't)
    vertical: float = 0.03  # a lift or lowering changes height at least this much
    drawer: float = 0.02
    hinge_deg: float = 15.0
    button: float = 0.004
    turn_deg: float = 20.0
    push_target: float = 0.07  # a pushed object ending this close to something names it


class GroundTruthAnnotator:
    """Labels segments from sim state (see the module docstring). The embedded default."""

    name = "ground_truth"

    def __init__(self, thresholds: GroundTruthThresholds | None = None):
        self.t = thresholds or GroundTruthThresholds()

    # -- helpers ----------------------------------------------------------------------------
    @staticmethod
    def _pos(scene: Mapping[str, ObjectState], name: str) -> np.ndarray:
        return np.asarray(scene[name].position, dtype=float)

    def _nearest(self, scene, point: np.ndarray, names, xy: bool = True) -> str | None:
        best, best_d = None, np.inf
        for n in names:
            p = self._pos(scene, n)
            d = float(np.linalg.norm((p - point)[:2] if xy else p - point))
            if xy:  # tie-break on height so a stacked pair resolves to the closer one
                d += 1e-3 * abs(p[2] - point[2])
            if d < best_d:
                best, best_d = n, d
        return best

    def _between_fingers(self, scene, name: str, gripper: np.ndarray) -> bool:
        """Held objects sit between the pads: under the site in xy, within the pads' height."""
        p = self._pos(scene, name)
        dz = p[2] - gripper[2]
        return bool(np.linalg.norm(p[:2] - gripper[:2]) < self.t.held_xy and -0.08 < dz < 0.03)

    def _movable(self, query: SegmentQuery) -> list[str]:
        names = [n for n in query.object_names if n in query.start.scene and n in query.end.scene]
        if query.movable_objects:
            return [n for n in names if n in query.movable_objects]
        return [n for n in names if object_kind(n) in {"block", "cup", "handle", "tap"}]

    # -- rules ------------------------------------------------------------------------------
    def _articulated(self, s, e, names: list[str], movable: Collection[str] = ()) -> SkillLabel | None:
        t = self.t
        if "drawer" in names and "cabinet" in names:
            d0 = np.linalg.norm(self._pos(s, "drawer")[:2] - self._pos(s, "cabinet")[:2])
            d1 = np.linalg.norm(self._pos(e, "drawer")[:2] - self._pos(e, "cabinet")[:2])
            if d1 - d0 > t.drawer:
                return SkillLabel(verb="Open", objects=("drawer",))
            if d0 - d1 > t.drawer:
                return SkillLabel(verb="Close", objects=("drawer",))
        for n in names:
            kind = object_kind(n)
            if kind in _HINGED and n not in movable:  # a free lid (a saucepan's) is carried, not hinged
                base = n.rsplit("_", 1)[0] if "_" in n else "box"
                if base in names:
                    a0 = _angle_deg(s[n].quat_wxyz, s[base].quat_wxyz)
                    a1 = _angle_deg(e[n].quat_wxyz, e[base].quat_wxyz)
                    if a0 - a1 > t.hinge_deg:
                        return SkillLabel(verb="Close", objects=(n,))
                    if a1 - a0 > t.hinge_deg:
                        return SkillLabel(verb="Open", objects=(n,))
            elif kind == "button" and self._pos(s, n)[2] - self._pos(e, n)[2] > t.button:
                return SkillLabel(verb="Press", objects=(n,))
            elif kind in _TURNED and _angle_deg(s[n].quat_wxyz, e[n].quat_wxyz) > t.turn_deg:
                return SkillLabel(verb="Turn", objects=(n,))
        return None

    def label_segment(self, query: SegmentQuery) -> SkillLabel:
        """One proposed label for segment ``query.segment`` (see the module docstring)."""
        s, e = query.start.scene, query.end.scene
        names = [n for n in query.object_names if n in s and n in e]
        if not names:
            return SkillLabel(verb="Move", objects=("gripper",))
        g0 = np.asarray(query.start.gripper_pose.position, dtype=float)
        g1 = np.asarray(query.end.gripper_pose.position, dtype=float)
        movable = self._movable(query) or names
        open0, open1 = query.gripper_transition
        if open0 and not open1:
            return SkillLabel(verb="Grasp", objects=(self._nearest(e, g1, movable, xy=False),))
        if not open0 and open1:
            return SkillLabel(verb="Release", objects=(self._nearest(s, g0, movable, xy=False),))

        part = self._articulated(s, e, names, set(query.movable_objects or ()))
        if part is not None:
            return part

        t = self.t
        dg = g1 - g0
        moved = {n: self._pos(e, n) - self._pos(s, n) for n in names}
        moving = [n for n in names if np.linalg.norm(moved[n]) > t.moved]
        carried = [
            n
            for n in moving
            if not open0
            and n in movable
            and np.linalg.norm(moved[n] - dg) < t.carried
            and (
                (self._between_fingers(s, n, g0) and self._between_fingers(e, n, g1))
                # held off-centre (a ring by one side): it follows the gripper exactly
                or (np.linalg.norm(moved[n] - dg) < t.carried / 2 and np.linalg.norm(dg) > 2 * t.vertical)
            )
        ]
        if carried:
            obj = max(carried, key=lambda n: np.linalg.norm(moved[n]))
            d = moved[obj]
            end = self._pos(e, obj)
            others = [n for n in names if n != obj and object_kind(n) not in {"handle"}]
            target = self._nearest(e, end, others) if others else None
            horizontal = float(np.linalg.norm(d[:2]))
            if d[2] > t.vertical and horizontal < t.vertical:
                return SkillLabel(verb="Lift", objects=(obj,))
            if target is None:
                return SkillLabel(verb="Move", objects=(obj,))
            if d[2] < -t.vertical and horizontal < t.vertical:
                kind = object_kind(target)
                verb = "Insert" if kind in _CONTAINERS else "Stack" if kind in _STACKABLE else "Place"
                return SkillLabel(verb=verb, objects=(obj, target))
            return SkillLabel(verb="Move", objects=(obj, target))
        if not (open0 is False and open1 is False):
            pushed = []  # the suite pushes with closed fingers; with open ones a released object settles
        elif query.movable_objects:
            pushed = [n for n in moving if n in movable and object_kind(n) not in {"handle", "knob", "tap"}]
        else:
            pushed = [n for n in moving if object_kind(n) not in _FIXED_KINDS and object_kind(n) != "handle"]
        if pushed:
            obj = max(pushed, key=lambda n: np.linalg.norm(moved[n]))
            end = self._pos(e, obj)
            others = [n for n in names if n != obj]
            target = self._nearest(e, end, others) if others else None
            if target is not None and np.linalg.norm(self._pos(e, target)[:2] - end[:2]) < t.push_target:
                verb = "Sweep" if object_kind(target) in _SWEPT_ONTO else "Push"
                return SkillLabel(verb=verb, objects=(obj, target))
            return SkillLabel(verb="Push", objects=(obj,))
        if dg[2] > t.vertical and np.linalg.norm(dg[:2]) < t.vertical:
            fixed = [n for n in names if n not in movable] or names
            return SkillLabel(verb="Move", objects=(self._nearest(s, g0, fixed),))
        return SkillLabel(verb="Reach", objects=(self._nearest(e, g1, names),))


def annotate_with_ground_truth(demo: Demo, movable_objects: Collection[str]) -> AnnotationResult:
    """Label ``demo`` with :class:`GroundTruthAnnotator` and the core's rules."""
    return annotate_demo(demo, GroundTruthAnnotator(), movable_objects)
