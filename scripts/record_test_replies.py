"""Re-record the embedded model's replies that tests/test_cli_rollout.py replays.

The replies are keyed by the exact request, so a change to the planner's or the ICL prompt (or
to the shipped library it draws examples and demos from) leaves them unmatched, and the tests
then fail, naming this script. Run it after such a change and commit the fixture files:

    .venv/bin/python scripts/record_test_replies.py

It asks the embedded model every request afresh (about 10 s each on 2 cores).
"""

from __future__ import annotations

import contextlib
import io
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dr_core.cli import main  # noqa: E402
from dr_core.data.paths import copy_library  # noqa: E402
from dr_core.envs import task_names  # noqa: E402

RECORDED = ROOT / "tests" / "fixtures" / "recorded"
# (fixture, predictor, tasks): what each test of tests/test_cli_rollout.py replays.
FIXTURES = [
    ("rollout_planner_unseen.jsonl", "recompose", task_names("unseen")),
    ("rollout_icl_close_drawer.jsonl", "icl", ["close_drawer"]),
]


def record(library: Path, fixture: Path, predictor: str, tasks: list[str]) -> None:
    fresh = fixture.with_suffix(".new")
    fresh.unlink(missing_ok=True)
    for task in tasks:
        argv = ["rollout", "--library", str(library), "--task", task, "--predictor", predictor,
                "--max-steps", "2", "--encoder", "none", "--record", str(fresh)]  # fmt: skip
        with contextlib.redirect_stdout(io.StringIO()):
            rc = main(argv)
        if rc != 0:
            raise SystemExit(f"dr {' '.join(argv)} exited with {rc}")
        print(f"{fixture.name}: {task} recorded", flush=True)
    fresh.replace(fixture)


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        lib = copy_library(ROOT / "assets" / "library", Path(tmp) / "library")
        for name, predictor, tasks in FIXTURES:
            record(lib, RECORDED / name, predictor, tasks)
