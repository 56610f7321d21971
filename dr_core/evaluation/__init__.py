"""The evaluation harness: the AGNOSTOS protocol and the paper's ablation grids, with reports.

::

    cfg = EvalConfig(library="libs/mine", tasks=("unseen",), predictor="recompose", planner="expert")
    run_evaluation(cfg, "runs/components", workers=2)   # resumable; one SQLite row per episode
    write_report("runs/components")                     # report.md, report.json, figures/*.html

``quality`` measures retrieval without an LLM; ``reference`` holds the published numbers.
"""

from dr_core.evaluation.exceptions import EvalError
from dr_core.evaluation.grids import COMPONENTS, GRIDS, make_grid
from dr_core.evaluation.protocol import (
    EvalConfig,
    TestEpisode,
    draw_test_episodes,
    load_or_draw_test_episodes,
    resolve_tasks,
)
from dr_core.evaluation.report import build_report, summarize, to_markdown, write_report
from dr_core.evaluation.runner import EpisodeWorker, RunOutcome, WorkUnit, run_evaluation, work_units
from dr_core.evaluation.store import EpisodeRow, RunStore, code_version, record_path
from dr_core.methods import build_predictor
from dr_core.run_config import RunConfig

__all__ = [
    "COMPONENTS",
    "GRIDS",
    "EpisodeRow",
    "EpisodeWorker",
    "EvalConfig",
    "EvalError",
    "RunConfig",
    "RunOutcome",
    "RunStore",
    "TestEpisode",
    "WorkUnit",
    "build_predictor",
    "build_report",
    "code_version",
    "draw_test_episodes",
    "load_or_draw_test_episodes",
    "make_grid",
    "record_path",
    "resolve_tasks",
    "run_evaluation",
    "summarize",
    "to_markdown",
    "work_units",
    "write_report",
]
