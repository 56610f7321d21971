"""The walk from the Rollout tab's Run to the first ``env.step``: which modules a reader passes
through, and which of them they come back to.

    MUJOCO_GL=egl python benchmarks/bench_walk.py [--predictor recompose sa-icl] [--show]

Calls the tab's own handler (``ui.tabs.rollout.start``) on a copy of the shipped library, with
the dashboard's default backends (``app.py``: the embedded LLM, isolated in a worker process;
the EfficientNet-Lite0 encoder; the LLM planner), and traces every call of a function of the
project's own code (``dr_core/``, ``ui/``) with ``sys.setprofile`` in every thread, until the
episode's first ``env.step``.

The walk is what a reader follows to get from Run to the step: the call stacks at the
**seams** of a run, namely the env's construction, each ``env.reset``, the construction of
each planner (an object with ``plan(instruction, observation)``) and predictor (one with a
``predict`` method), the first ``predict`` and the first ``env.step``. Stacked in time order,
each seam's stack adds the frames below the part it shares with the previous seam's (a
depth-first walk of the tree those stacks make), and each new frame names its module. Printed:

- ``modules``: the distinct modules of the walk;
- ``revisited``: modules the walk enters again after leaving them (a climb back up, or a
  second descent into the same module from elsewhere), with how many times each is entered;
- ``resets``: how many times the env is reset before its first step.

``--show`` prints the walk itself, a module a line, indented by depth.
"""

from __future__ import annotations

import argparse
import functools
import inspect
import itertools
import shutil
import sqlite3
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
ROOTS = (str(REPO / "dr_core") + "/", str(REPO / "ui") + "/")


def module_of(filename: str) -> str | None:
    if not filename.startswith(ROOTS):
        return None
    rel = Path(filename).relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@dataclass
class Seam:
    kind: str  # env, reset, planner, predictor, predict, step
    stack: tuple[tuple[int, str], ...]  # (call number, module) from the outermost project frame


@dataclass
class Tracer:
    """Keeps each thread's stack of project frames and the stacks at the seams."""

    seams: list[Seam] = field(default_factory=list)
    done: threading.Event = field(default_factory=threading.Event)
    _stacks: dict[int, list[tuple[int, str, int]]] = field(default_factory=dict)
    _root: tuple[tuple[int, str, int], ...] = ()
    _predicted: bool = False
    _calls: itertools.count = field(default_factory=itertools.count)

    def _stack(self) -> list[tuple[int, str, int]]:
        tid = threading.get_ident()
        if tid not in self._stacks:
            # A thread started from a traced one continues the starter's walk.
            self._stacks[tid] = list(self._root)
        return self._stacks[tid]

    def profile(self, frame: FrameType, event: str, arg: Any) -> None:
        if self.done.is_set() or event not in ("call", "return"):
            return
        mod = module_of(frame.f_code.co_filename)
        if mod is None:
            return
        stack = self._stack()
        # A call is named by its number, not id(frame): a finished frame's id is reused.
        if event == "return":
            if stack and stack[-1][2] == id(frame):
                stack.pop()
        else:
            stack.append((next(self._calls), mod, id(frame)))
        if threading.current_thread() is threading.main_thread():
            # Where a thread started now begins: the main thread's stack as it is, after
            # returns too (else a thread would start inside a call that has finished).
            self._root = tuple(stack)
        if event == "return":
            return
        kind = self._seam(frame)
        if kind:
            self.seams.append(Seam(kind, tuple((n, m) for n, m, _ in stack)))
            if kind == "step":
                self.done.set()

    def _seam(self, frame: FrameType) -> str | None:
        name = frame.f_code.co_name
        owner = frame.f_locals.get("self") if frame.f_code.co_argcount else None
        if owner is None:
            return None
        cls = type(owner)
        is_env = all(hasattr(cls, a) for a in ("reset", "step", "get_state"))
        if name == "__init__":
            if is_env:
                return "env"
            if hasattr(cls, "predict"):
                return "predictor"
            if _is_planner(cls):
                return "planner"
        if is_env and name in ("reset", "step"):
            return name
        if name == "predict" and not self._predicted and hasattr(cls, "predict"):
            self._predicted = True
            return "predict"
        return None


@functools.cache
def _is_planner(cls: type) -> bool:
    """A task planner (``plan(instruction, observation)``), not any object with a ``plan``
    method (the arm's controller has one)."""
    plan = getattr(cls, "plan", None)
    if not callable(plan):
        return False
    try:
        return "instruction" in inspect.signature(plan).parameters
    except (TypeError, ValueError):
        return False


def walk(seams: list[Seam]) -> list[tuple[int, str]]:
    """(depth, module) for each module the walk enters, in order."""
    out: list[tuple[int, str]] = []
    prev: tuple[tuple[int, str], ...] = ()
    for s in seams:
        common = 0
        while common < min(len(prev), len(s.stack)) and prev[common][0] == s.stack[common][0]:
            common += 1
        last = s.stack[common - 1][1] if common else None
        for depth in range(common, len(s.stack)):
            mod = s.stack[depth][1]
            if mod != last:
                out.append((depth, mod))
            last = mod
        prev = s.stack
    return out


def library_copy(tmp: Path) -> Path:
    shipped = REPO / "assets" / "library"
    lib = tmp / "library"
    shutil.copytree(shipped, lib, ignore=shutil.ignore_patterns("*.db*"))
    src, out = sqlite3.connect(shipped / "library.db"), sqlite3.connect(lib / "library.db")
    src.backup(out)
    src.close()
    out.close()
    return lib


def measure(lib: Path, predictor: str, task: str, seed: int) -> tuple[Tracer, float]:
    from dr_core.methods import llm_settings
    from dr_core.run_config import RunConfig
    from dr_core.workbench.rollout import RolloutRunner
    from dr_core.workspace import Workspace
    from ui.context import UIContext
    from ui.tabs import rollout as tab

    llm = llm_settings("embedded", isolation="auto")
    ws = Workspace(lib, RunConfig(llm=llm, encoder="efficientnet-lite0", planner="llm"))
    ctx = UIContext(ws=ws, runner=RolloutRunner(ws, None, recordings_dir=lib.parent / "recordings"))
    tracer = Tracer()
    t0 = time.perf_counter()
    threading.setprofile(tracer.profile)
    sys.setprofile(tracer.profile)
    try:
        job, *_ = tab.start(ctx, None, task, seed, predictor, 0, False, "mujoco", -1, "1", False)
    finally:
        sys.setprofile(None)
        threading.setprofile(None)
    if not tracer.done.wait(600):
        raise SystemExit(f"{predictor}: no env.step within 600 s (error: {job.error})")
    elapsed = time.perf_counter() - t0
    ctx.runner.stop(job)
    job.thread.join(120)
    return tracer, elapsed


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--predictor", nargs="+", default=["recompose", "sa-icl"])
    p.add_argument("--task", default="put_rubbish_in_bin")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--show", action="store_true", help="print each walk, a module a line")
    args = p.parse_args()
    print(f"$ python benchmarks/bench_walk.py --predictor {' '.join(args.predictor)} --task {args.task}")
    with tempfile.TemporaryDirectory(prefix="dr-walk-") as tmp:
        lib = library_copy(Path(tmp))
        for name in args.predictor:
            tracer, elapsed = measure(lib, name, args.task, args.seed)
            steps = walk(tracer.seams)
            entered = Counter(m for _, m in steps)
            again = {m: n for m, n in entered.items() if n > 1}
            kinds = Counter(s.kind for s in tracer.seams)
            print(
                f"{name}: modules {len(entered)}, revisited {len(again)}"
                f"{' (' + ', '.join(f'{m} x{n}' for m, n in sorted(again.items())) + ')' if again else ''}, "
                f"resets {kinds['reset']}, seams {dict(kinds)}, {elapsed:.1f} s to the first step"
            )
            if args.show:
                for depth, mod in steps:
                    print(f"  {'  ' * depth}{mod}")


if __name__ == "__main__":
    main()
