"""A private copy of the shipped library per test, and a scripted chat model."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

SHIPPED = Path(__file__).resolve().parents[2] / "assets" / "library"


@pytest.fixture
def library_dir(tmp_path):
    if not (SHIPPED / "library.db").exists():
        pytest.skip("the shipped library is missing; build it with dr build-library")
    dst = tmp_path / "library"
    shutil.copytree(SHIPPED, dst, ignore=shutil.ignore_patterns("*.db-wal", "*.db-shm", "features"))
    # Copy the database through SQLite so a concurrent writer's WAL is included.
    import sqlite3

    src = sqlite3.connect(SHIPPED / "library.db")
    out = sqlite3.connect(dst / "library.db")
    src.backup(out)
    src.close()
    out.close()
    return dst


class ScriptedLLM:
    """Stands in for a 7B chat model: replies from a list, through the real BaseClient loop."""

    def __new__(cls, replies):
        from dr_core.llm.base import BaseClient, Completion

        class _Client(BaseClient):
            name = "scripted"
            model = "script"

            def __init__(self):
                super().__init__()
                self.replies = list(replies)
                self.requests = []

            def _generate(self, messages, settings, constraint):
                self.requests.append(messages)
                text = self.replies.pop(0) if len(self.replies) > 1 else self.replies[0]
                return Completion(text=text, model=self.model, backend=self.name)

        return _Client()


@pytest.fixture
def ws(library_dir):
    from dr_core.run_config import RunConfig
    from dr_core.workspace import Workspace

    # The scripted client stands in for a served 7B model, which reads the paper's prompt (the
    # embedded model reads its compact profile: test_workbench_retrieval's relative test).
    served = {"backend": "openai", "model": "scripted", "base_url": "http://127.0.0.1:9/v1"}
    w = Workspace(library_dir, RunConfig(planner="expert", encoder="none", llm=served))
    w.use_llm(ScriptedLLM(["[[60, 40, 30, 0, 36, 36, 1], [60, 40, 20, 0, 36, 36, 0]]"]))
    yield w
    w.close()
