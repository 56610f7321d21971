"""Label review: what the dashboard's Library tab shows and does, without any UI code.

Every function takes the :class:`~dr_core.workspace.Workspace` and plain values and returns
plain values, so the Gradio handlers stay thin and these are unit-tested directly.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dr_core.data.records import Demo
from dr_core.data.store.layout import DISPLAY_SUFFIX
from dr_core.decompose.skills import SkillLabel, validate_labels
from dr_core.exceptions import DRError, SkillLabelError
from dr_core.workbench.positions import object_names, positions_text

STATUSES = ("unlabelled", "proposed", "auto", "reviewed", "edited")
# RLBench's cameras, in the order the Library tab shows them.
CAMERA_ORDER = ("front", "overhead", "left_shoulder", "right_shoulder", "wrist")
EPISODE_COLUMNS = ["demo", "task", "split", "segments", "status", "flagged", "skills"]


def is_proposal(source: str) -> bool:
    """A label from an annotator that saw no simulator state (the rule annotator, a VLM): a
    proposal until a person reviews it."""
    return source == "rules" or source.startswith("vlm:")


def label_status(demo: Demo, reviewed: bool = False) -> str:
    """unlabelled (a segment has no label), reviewed (a person checked the labels and marked
    them so, with no change since), edited (a person set at least one), proposed (a label is
    a proposal of the rules or a VLM), or auto (the ground-truth annotator's)."""
    skills = demo.skills
    if any(s is None for s in skills):
        return "unlabelled"
    if reviewed:
        return "reviewed"
    if any(s.source == "human" for s in skills if s is not None):
        return "edited"
    if any(is_proposal(s.source) for s in skills if s is not None):
        return "proposed"
    return "auto"


@dataclass(frozen=True, kw_only=True)
class EpisodeFilter:
    task: str | None = None
    split: str | None = None
    skill: str | None = None  # a verb: demos with at least one segment of it
    status: str | None = None
    flagged: bool | None = None

    def __post_init__(self) -> None:
        if self.status is not None and self.status not in STATUSES:
            raise DRError(f"unknown label status {self.status!r}; valid: {', '.join(STATUSES)}")


def episode_rows(ws: Any, filt: EpisodeFilter | None = None) -> list[list[Any]]:
    """Rows of the episode list (columns: :data:`EPISODE_COLUMNS`)."""
    filt = filt or EpisodeFilter()
    summaries = {s.id: s for s in ws.store.list_demos(task=filt.task, split=filt.split, flagged=filt.flagged)}
    reviewed = ws.store.reviewed_ids()
    rows = []
    for demo in ws.demos():
        s = summaries.get(demo.id)
        if s is None:
            continue
        status = label_status(demo, demo.id in reviewed)
        if filt.status is not None and status != filt.status:
            continue
        verbs = [x.verb for x in demo.skills if x is not None]
        if filt.skill and filt.skill not in verbs:
            continue
        rows.append(
            [
                demo.id,
                demo.task,
                s.split or "",
                demo.num_segments,
                status,
                "yes" if s.flagged else "",
                ", ".join(str(x) for x in demo.skills if x is not None),
            ]
        )
    return rows


@dataclass(frozen=True, kw_only=True)
class FrameView:
    index: int  # keyframe index k (0 = o_0)
    frame: int  # dense frame
    image: str | None  # file path of the front image (its display render when the library has one)
    label: str  # "" for o_0 or an unlabelled segment
    source: str
    action: str  # the 7 ints as text
    gripper: str  # open / closed
    views: tuple[tuple[str, str], ...] = ()  # (camera, file path) per camera, display renders first


def camera_views(images: Any) -> tuple[tuple[str, str], ...]:
    """(camera, path) for each camera of a keyframe, RLBench order first; a camera's display
    render (``<camera>_display``) stands for it when stored, else its feature image."""
    paths = {k: str(v) for k, v in images.items() if isinstance(v, Path)}
    cams = [c for c in CAMERA_ORDER if c in paths or c + DISPLAY_SUFFIX in paths]
    cams += sorted({k.removesuffix(DISPLAY_SUFFIX) for k in paths} - set(cams))
    return tuple((c, paths.get(c + DISPLAY_SUFFIX) or paths[c]) for c in cams)


@dataclass(frozen=True, kw_only=True)
class DemoView:
    demo_id: str
    task: str
    instruction: str
    version: int
    flagged: bool
    flag_note: str
    status: str  # label_status: unlabelled, proposed, auto, reviewed or edited
    frames: tuple[FrameView, ...]
    movable: tuple[str, ...]
    scene_objects: tuple[str, ...]
    positions: str  # o_0's object positions as the tab edits them (workbench.positions)


def demo_view(ws: Any, demo_id: str) -> DemoView:
    demo = ws.store.get_demo(demo_id)
    summary = next((s for s in ws.store.list_demos(search=demo_id) if s.id == demo_id), None)
    frames = []
    for k, kf in enumerate(demo.keyframes):
        views = camera_views(kf.images)
        front = dict(views).get("front")
        frames.append(
            FrameView(
                index=k,
                frame=kf.frame,
                image=front,
                views=views,
                label=str(kf.label) if kf.label else "",
                source=kf.label.source if kf.label else "",
                action=json.dumps(list(kf.action.discrete)) if kf.action else "(o_0: start)",
                gripper="open" if kf.gripper_open else "closed",
            )
        )
    return DemoView(
        demo_id=demo.id,
        task=demo.task,
        instruction=demo.instruction,
        version=ws.store.demo_version(demo.id),
        flagged=bool(summary.flagged) if summary else False,
        flag_note=summary.flag_note if summary else "",
        status=label_status(demo, demo.id in ws.store.reviewed_ids()),
        frames=tuple(frames),
        movable=review_objects(ws, demo)[0],
        scene_objects=tuple(sorted(demo.keyframes[0].scene)),
        positions=positions_text(demo, object_names(ws, demo)),
    )


@dataclass(frozen=True, kw_only=True)
class LabelCheck:
    ok: bool
    errors: tuple[str, ...]
    warnings: tuple[str, ...]

    @property
    def message(self) -> str:
        if self.ok and not self.warnings:
            return "valid"
        return "\n".join([f"error: {e}" for e in self.errors] + [f"warning: {w}" for w in self.warnings])


def review_objects(ws: Any, demo: Demo) -> tuple[tuple[str, ...], set[str] | None]:
    """(movable objects, object names) a demo's labels are checked against: the task registry's
    and the scene's; for a task the registry does not know, the library's task metadata, and
    for a demo recorded with no object positions the metadata's names (None: no name check)."""
    movable = ws.movable_objects(demo.task)
    meta = ws.store.metadata.tasks.get(demo.task)
    if not movable and meta is not None:
        movable = tuple(meta.movable_objects)
    objects = set(demo.keyframes[0].scene) or (
        set(meta.objects) if meta is not None and meta.objects else None
    )
    return movable, objects


def check_label(ws: Any, demo_id: str, segment: int, text: str) -> LabelCheck:
    """Live validation of an edit of segment ``segment`` (0-based) in the context of the demo:
    the grammar, the vocabulary, the gripper constraints, the scene's objects and the object in
    the gripper. Warnings the edit causes on other segments (a later skill that no longer acts
    on the held object) are listed too, with their segment."""
    demo = ws.store.get_demo(demo_id)
    if not 0 <= segment < demo.num_segments:
        return LabelCheck(
            ok=False,
            errors=(f"segment {segment + 1} does not exist; the demo has {demo.num_segments} segments",),
            warnings=(),
        )
    try:
        label = SkillLabel.parse(text, ws.store.vocabulary)
    except SkillLabelError as e:
        return LabelCheck(ok=False, errors=(str(e),), warnings=())
    labels: list[SkillLabel | str | None] = list(demo.skills)
    labels[segment] = label
    movable, objects = review_objects(ws, demo)
    context = (demo.gripper_open, movable, objects)
    report = validate_labels(labels, *context, ws.store.vocabulary)
    errors, warnings = report.for_segment(segment)
    before = {str(w) for w in validate_labels(demo.skills, *context, ws.store.vocabulary).warnings}
    caused = [str(w) for w in report.warnings if w.segment not in (None, segment) and str(w) not in before]
    return LabelCheck(ok=not errors, errors=tuple(errors), warnings=tuple(warnings + caused))


def save_label(
    ws: Any, demo_id: str, segment: int, text: str, expected_version: int, *, user: str = "human"
) -> int:
    """Validate and durably save one label; returns the demo's new version.

    A stale ``expected_version`` (someone else saved first) raises the store's
    ``LabelConflictError``; an invalid label raises :class:`SkillLabelError`. Nothing is
    written in either case.
    """
    check = check_label(ws, demo_id, segment, text)
    if not check.ok:
        raise SkillLabelError("; ".join(check.errors))
    version = ws.store.set_label(demo_id, segment, text, source=user, expected_version=expected_version)
    ws.invalidate()
    return version


def undo(ws: Any, demo_id: str, expected_version: int, *, user: str = "human") -> str:
    entry = ws.store.undo_last(demo_id, source=user, expected_version=expected_version)
    ws.invalidate()
    if entry is None:
        return "nothing to undo"
    return f"undid segment {entry.segment + 1}: {entry.new or '(none)'} -> {entry.old or '(none)'}"


def redo(ws: Any, demo_id: str, expected_version: int, *, user: str = "human") -> str:
    entry = ws.store.redo_last(demo_id, source=user, expected_version=expected_version)
    ws.invalidate()
    if entry is None:
        return "nothing to redo"
    return f"redid segment {entry.segment + 1}: {entry.old or '(none)'} -> {entry.new or '(none)'}"


def mark_reviewed(ws: Any, demo_id: str, expected_version: int, *, user: str = "human") -> int:
    return ws.store.mark_reviewed(demo_id, source=user, expected_version=expected_version)


def set_flag(ws: Any, demo_id: str, flagged: bool, note: str, expected_version: int) -> int:
    return ws.store.set_flag(demo_id, flagged, note, expected_version=expected_version)


def history_rows(ws: Any, demo_id: str, limit: int = 50) -> list[list[Any]]:
    import datetime as dt

    rows = []
    for e in ws.store.label_history(demo_id, limit=limit):
        when = dt.datetime.fromtimestamp(e.changed_at).strftime("%Y-%m-%d %H:%M:%S")
        rows.append(
            [
                when,
                e.segment + 1,
                e.old or "",
                e.new or "",
                e.source,
                e.kind + (" (undone)" if e.undone else ""),
            ]
        )
    return rows


def export_labels(ws: Any, path: str | Path) -> Path:
    """Write every label, flag, review mark and label history entry to ``path`` (the store's
    lossless export, segments numbered from 1 as the Library tab numbers them)."""
    path = Path(path)
    ws.store.export_labels(path)
    return path


# -- charts --------------------------------------------------------------------------------------
def skill_frequency(demos: Sequence[Demo]) -> list[tuple[str, int]]:
    """Verb counts over every labelled segment (the paper's figure 3a), most frequent first."""
    c = Counter(s.verb for d in demos for s in d.skills if s is not None)
    return sorted(c.items(), key=lambda kv: (-kv[1], kv[0]))


def coverage_per_task(demos: Sequence[Demo]) -> list[tuple[str, float, int]]:
    """(task, fraction of segments labelled, demos) per task."""
    per: dict[str, list[int]] = {}
    for d in demos:
        t = per.setdefault(d.task, [0, 0, 0])
        t[0] += sum(s is not None for s in d.skills)
        t[1] += d.num_segments
        t[2] += 1
    return [(task, (a / b if b else 0.0), n) for task, (a, b, n) in sorted(per.items())]


def skill_frequency_figure(demos: Sequence[Demo]) -> Any:
    import plotly.graph_objects as go

    freq = skill_frequency(demos)
    fig = go.Figure(go.Bar(x=[v for v, _ in freq], y=[n for _, n in freq], marker_color="#4C78A8"))
    fig.update_layout(
        title="Skill frequency across the library",
        xaxis_title="verb",
        yaxis_title="segments",
        height=320,
        margin=dict(l=40, r=10, t=40, b=40),
    )
    return fig


def coverage_figure(demos: Sequence[Demo]) -> Any:
    import plotly.graph_objects as go

    cov = coverage_per_task(demos)
    fig = go.Figure(
        go.Bar(
            x=[t for t, _, _ in cov],
            y=[100 * f for _, f, _ in cov],
            marker_color="#54A24B",
            text=[f"{n} demos" for _, _, n in cov],
        )
    )
    fig.update_layout(
        title="Label coverage per task",
        yaxis_title="% segments labelled",
        yaxis_range=[0, 100],
        height=320,
        margin=dict(l=40, r=10, t=40, b=80),
    )
    return fig
