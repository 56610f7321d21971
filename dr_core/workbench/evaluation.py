"""The Evaluation tab's logic: list runs, show their tables and figures, open episode traces."""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

from dr_core.exceptions import DRError

EPISODE_COLUMNS = ["method", "task", "episode", "seed", "success", "outcome", "steps", "reason"]


RUNS_DIR = "runs"  # under the library folder: the default runs folder of the dashboard
QUICK_RUN = "quick"  # the folder name of the tab's one-episode run


def canonical(path: str | Path) -> str:
    """The one spelling of a folder the tab shows and compares: absolute, resolved, ``~`` expanded.
    The run dropdown's choices and its value are both made with it."""
    return str(Path(path).expanduser().resolve())


def runs_root(library: str | Path) -> Path:
    """``$DR_RUNS``, else ``<library>/runs``: a folder the dashboard may write without a login
    (never the server's working directory, which may be a source checkout)."""
    env = os.environ.get("DR_RUNS", "").strip()
    return Path(canonical(env if env else Path(library) / RUNS_DIR))


def list_runs(root: str | Path) -> list[str]:
    """The run folders (holding a run.db) directly in ``root``, spelled by :func:`canonical`."""
    root = Path(root).expanduser()
    if not root.is_dir():
        return []
    return sorted(canonical(p) for p in root.iterdir() if (p / "run.db").is_file())


def quick_run_dir(root: str | Path) -> str:
    """Where the tab's quick run writes: ``<root>/quick``."""
    return canonical(Path(root).expanduser() / QUICK_RUN)


def quick_run_args(root: str | Path, library: str | Path | None = None) -> list[str]:
    """`dr eval` arguments of a run that takes seconds: the recomposer with dual-library
    retrieval (cdl) on the oracle plan, one episode of the first unseen task, one seed."""
    from dr_core.envs import task_names

    args = ["eval", "--predictor", "recompose", "--planner", "expert", "--values", "cdl"]
    args += ["--tasks", task_names("unseen")[0], "--episodes", "1", "--seeds", "1"]
    args += ["--encoder", "none", "--no-figures", "--resume"]  # --resume: a rerun is a no-op
    if library is not None and not _is_default_library(library):
        args += ["--library", str(Path(library).resolve())]
    return [*args, "--out", quick_run_dir(root)]


def _is_default_library(library: str | Path) -> bool:
    from dr_core.data.paths import default_library_path

    try:
        return Path(library).resolve() == default_library_path().resolve()
    except DRError:  # $DR_LIBRARY names no library: spell the path out
        return False


def quick_run_hint(root: str | Path, library: str | Path | None = None) -> str:
    """Markdown for the tab: where runs are looked for and the command that makes one."""
    runs = list_runs(root)
    where = canonical(root)
    head = f"{len(runs)} run(s) in `{where}`." if runs else f"No evaluation runs in `{where}` yet."
    args = quick_run_args(root, library)
    # Three shell lines: the method, the episodes, the folders.
    a, b = args.index("--tasks"), args.index("--library" if "--library" in args else "--out")
    cmd = " \\\n    ".join(shlex.join(part) for part in (["dr", *args[:a]], args[a:b], args[b:]))
    return (
        f"{head} The button makes one (a few seconds) in `{quick_run_dir(root)}`; or in a shell:"
        f"\n\n```\n{cmd}\n```\n\n"
        "For the paper's grid drop `--values`, `--planner` and `--encoder`, and use "
        "`--tasks unseen --seeds 3 --episodes 25`."
    )


def make_quick_run(root: str | Path, library: str | Path | None = None, timeout_s: float = 600) -> str:
    """Run :func:`quick_run_args` in a child process (the simulator's GL context stays out of
    the server); returns the run directory."""
    args = quick_run_args(root, library)
    out = args[-1]
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "dr_core", *args],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
        )
    except subprocess.TimeoutExpired:
        raise DRError(f"the quick evaluation run took over {timeout_s:.0f} s; see {out}") from None
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        raise DRError(f"dr eval failed (exit {proc.returncode}): {' / '.join(tail) or 'no output'}")
    return out


def run_view(run_dir: str) -> tuple[str, Any, list[list[Any]]]:
    """(Markdown table, per-task bar figure, episode rows) of a run directory."""
    import plotly.graph_objects as go

    from dr_core.evaluation.report import build_report, to_markdown
    from dr_core.evaluation.store import RunStore

    if not run_dir or not (Path(run_dir) / "run.db").is_file():
        raise DRError(
            f"{run_dir or '(none)'} is not an evaluation run (no run.db); make one with `dr eval --out DIR`"
        )
    report = build_report(run_dir)
    tasks = [t["name"] for t in report["tasks"]]
    fig = go.Figure()
    for m in report["methods"]:
        res = report["results"][m["name"]]["tasks"]
        fig.add_bar(name=m["name"], x=tasks, y=[100 * (res.get(t, {}).get("mean") or 0.0) for t in tasks])
    fig.update_layout(
        barmode="group",
        yaxis_title="success %",
        yaxis_range=[0, 100],
        height=360,
        margin=dict(l=40, r=10, t=30, b=120),
    )
    with RunStore.open(run_dir) as store:
        rows = [
            [r.method, r.task, r.episode, r.seed, "yes" if r.success else "", r.outcome, r.steps, r.reason]
            for r in store.rows()
        ]
    return to_markdown(report), fig, rows


def episode_trace(run_dir: str, method: str, task: str, episode: int, seed: int) -> dict[str, Any]:
    from dr_core.evaluation.store import RunStore

    with RunStore.open(run_dir) as store:
        return store.trace(method, task, int(episode), int(seed))


def trace_views(trace: dict[str, Any]) -> tuple[str, list[list[Any]], str, str, list[list[Any]]]:
    """The Retrieval and Rollout views of a stored episode: (plan, ranking rows of the first
    decision, its prompt, its reply, the step rows)."""
    decisions = trace.get("decisions") or []
    first = decisions[0] if decisions else {}
    retrieval = first.get("retrieval") or {}
    ranking = [
        [
            d.get("rank", ""),
            d.get("library", ""),
            d.get("demo_id", ""),
            "",
            _f(d.get("visual")),
            _f(d.get("visual_norm")),
            _f(d.get("plan")),
            _f(d.get("fused")),
            "pinned" if d.get("pinned") else "",
        ]
        for d in retrieval.get("demos", [])
    ]
    prompt = first.get("prompt") or {}
    text = "\n\n".join(s["text"] for s in prompt.get("sections", [])) or "(this predictor builds no prompt)"
    steps = [
        [
            s["step"],
            s.get("skill", ""),
            json.dumps(s["action"]),
            "({:.3f}, {:.3f}, {:.3f})".format(*s["executed_position"]),
            "open" if s["gripper_open"] else "closed",
            s["status"],
        ]
        for s in trace.get("steps", [])
    ]
    return ", ".join(first.get("plan", [])), ranking, text, first.get("reply", ""), steps


def _f(x: Any) -> str:
    return "" if x is None else f"{x:.3f}"
