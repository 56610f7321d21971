"""Batch import of RLBench / AGNOSTOS demo folders with a report: each episode read in the
sandboxed child (:mod:`dr_core.decompose.importers.sandbox`), a bad one reported and skipped.

Its own module because the sandbox's child imports :mod:`dr_core.decompose.importers.rlbench`: the
batch driver sits above both, so neither imports the other back.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dr_core.data.records import Demo
from dr_core.decompose.importers.exceptions import RLBenchImportError
from dr_core.decompose.importers.rlbench import (
    EpisodeRef,
    RLBenchImportConfig,
    demo_id_for,
    find_episodes,
    import_episode,
)
from dr_core.decompose.importers.sandbox import ImportSandbox, SandboxLimits


@dataclass(frozen=True, kw_only=True)
class EpisodeProblem:
    """An error or warning about one episode."""

    path: Path
    task: str
    episode: int
    message: str

    def __str__(self) -> str:
        return f"{self.task} episode{self.episode} ({self.path}): {self.message}"

    def to_dict(self) -> dict[str, Any]:
        return {"path": str(self.path), "task": self.task, "episode": self.episode, "message": self.message}


@dataclass(frozen=True, kw_only=True)
class ImportReport:
    """What an import produced: demos, per-episode errors (skipped) and warnings (imported)."""

    root: Path
    episodes_found: int
    demos: tuple[Demo, ...] = ()
    errors: tuple[EpisodeProblem, ...] = ()
    warnings: tuple[EpisodeProblem, ...] = ()

    @property
    def ok(self) -> bool:
        return not self.errors

    def summary(self) -> str:
        tasks: dict[str, int] = {}
        for d in self.demos:
            tasks[d.task] = tasks.get(d.task, 0) + 1
        lines = [
            f"{len(self.demos)} of {self.episodes_found} episodes imported from {self.root}"
            + (f", {len(self.errors)} failed" if self.errors else "")
        ]
        lines += [f"  {t}: {c} demos" for t, c in sorted(tasks.items())]
        lines += [f"error: {e}" for e in self.errors]
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return {
            "root": str(self.root),
            "episodes_found": self.episodes_found,
            "demos": [d.id for d in self.demos],
            "errors": [e.to_dict() for e in self.errors],
            "warnings": [w.to_dict() for w in self.warnings],
        }


def _id_problem(demo_id: str) -> str | None:
    """Why ``demo_id`` cannot name a demo in a library (None when it can)."""
    from dr_core.data.store import _check_id
    from dr_core.exceptions import LibraryError

    try:
        _check_id(demo_id)
    except LibraryError as e:
        return f"{e}; rename the task folder"
    return None


def import_rlbench(
    root: str | Path,
    config: RLBenchImportConfig | None = None,
    tasks: Iterable[str] | None = None,
    progress: Callable[[int, int, EpisodeRef], None] | None = None,
    sandbox: Any = "default",
) -> ImportReport:
    """Import every episode under ``root``; a bad episode is reported and skipped, never fatal.

    A task folder whose name cannot name a demo, and two episode folders that make the same
    demo id (``episode1`` next to ``episode0001``), are errors of those episodes.

    Args:
        progress: called as ``progress(i, total, ref)`` before each episode (for a progress bar).
        sandbox: :class:`~dr_core.decompose.importers.sandbox.SandboxLimits` of the child process that
            reads the (untrusted) files; ``"default"`` for the default limits; ``None`` reads
            them in this process (trusted data only).
    """
    config = config or RLBenchImportConfig()
    refs = find_episodes(root, tasks)
    demos, errors, warnings = [], [], []
    by_id: dict[str, EpisodeRef] = {}
    box = None
    if sandbox is not None and refs:
        box = ImportSandbox(config, SandboxLimits() if sandbox == "default" else sandbox)
    try:
        for i, ref in enumerate(refs):
            if progress is not None:
                progress(i, len(refs), ref)

            def problem(msg: str, ref: EpisodeRef = ref) -> None:
                errors.append(EpisodeProblem(path=ref.path, task=ref.task, episode=ref.episode, message=msg))

            bad_id = _id_problem(demo_id_for(ref.task, ref.variation or 0, ref.episode))
            if bad_id is not None:
                problem(f"task folder {ref.task!r} cannot name a demo: {bad_id}")
                continue
            try:
                demo, warns = box.import_episode(ref) if box is not None else import_episode(ref, config)
            except Exception as e:  # one bad episode must not stop the batch
                msg = str(e) if isinstance(e, RLBenchImportError) else f"{type(e).__name__}: {str(e)[:300]}"
                problem(msg)
                continue
            bad_id = _id_problem(demo.id)
            if bad_id is not None:
                problem(bad_id)
                continue
            if demo.id in by_id:
                first = by_id[demo.id]
                problem(
                    f"{ref.path.name} and {first.path.name} both make demo id {demo.id!r} (episode "
                    f"numbers are compared as numbers); rename one folder. {first.path.name} was "
                    f"imported, {ref.path.name} skipped"
                )
                continue
            by_id[demo.id] = ref
            demos.append(demo)
            # Identical warnings on every frame would flood the report; keep each once.
            for w in dict.fromkeys(warns):
                warnings.append(EpisodeProblem(path=ref.path, task=ref.task, episode=ref.episode, message=w))
    finally:
        if box is not None:
            box.close()
    return ImportReport(
        root=Path(root),
        episodes_found=len(refs),
        demos=tuple(demos),
        errors=tuple(errors),
        warnings=tuple(warnings),
    )
