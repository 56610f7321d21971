"""Fixtures of the evaluation tests: a copy of the shipped library and small run configs."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

pytest.importorskip("mujoco")

from dr_core.envs import task_names  # noqa: E402
from dr_core.evaluation import EvalConfig  # noqa: E402
from dr_core.llm import BaseClient, Completion  # noqa: E402
from dr_core.run_config import RunConfig

L2_TASK = task_names("unseen_l2")[0]  # a Level-2 task of the registry

SHIPPED = Path(__file__).resolve().parents[2] / "assets" / "library"
REPLIES = (
    "[[50, 50, 40, 0, 36, 36, 1], [50, 50, 30, 0, 36, 36, 0]]",
    "[[45, 55, 35, 0, 36, 36, 1]]",
    "[[55, 45, 45, 0, 36, 36, 0], [55, 45, 50, 0, 36, 36, 0]]",
)


class HashedLLM(BaseClient):
    """A scripted LLM whose reply depends only on the request (so call order never matters)."""

    name = "scripted"
    model = "hashed"

    def __init__(self, *, fail: bool = False):
        super().__init__()
        self.calls = 0
        self.fail = fail

    def _generate(self, messages, settings, constraint):
        self.calls += 1
        if self.fail:
            raise AssertionError("the model was asked although every reply is recorded")
        digest = hashlib.sha256("".join(m.content for m in messages).encode()).digest()
        text = REPLIES[digest[0] % len(REPLIES)]
        skills = getattr(constraint, "skills", None)  # the relative style: one line per plan skill
        if skills:
            lines = [f"{sk}: [0, 0, {digest[i % 32] % 9}, 0, 36, 36, 1]" for i, sk in enumerate(skills)]
            text = "\n".join(lines)
        return Completion(text=text, model=self.model, backend=self.name)


@pytest.fixture(scope="session")
def shipped_copy(tmp_path_factory):
    if not (SHIPPED / "library.db").exists():
        pytest.skip("no shipped library")
    from dr_core.data.paths import copy_library

    return copy_library(SHIPPED, tmp_path_factory.mktemp("lib") / "library")


@pytest.fixture
def recompose_config(shipped_copy):
    """Two tasks (one per level), the recomposer on the expert plan: no model at all."""
    return EvalConfig(
        run=RunConfig(
            library=str(shipped_copy), planner="expert", encoder="none", predictor={"kind": "recompose"}
        ),
        tasks=("close_drawer", L2_TASK),
        seeds=2,
        episodes=1,
        max_steps=6,
    )


@pytest.fixture
def hashed_llm():
    """The HashedLLM class (tests import nothing from conftest under importlib mode)."""
    return HashedLLM
