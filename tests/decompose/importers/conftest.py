"""RLBench-format fixtures written by the tests themselves (no downloads)."""

from __future__ import annotations

import shutil

import pytest

from tests.rlbench_fixture import write_dataset


@pytest.fixture(scope="session")
def rlbench_dataset(tmp_path_factory):
    """Two tasks x two episodes, written once per session (treat as read-only)."""
    root = tmp_path_factory.mktemp("rlbench")
    episodes = write_dataset(root, tasks=("stack_blocks", "put_rubbish_in_bin"), episodes=2)
    return root, episodes


@pytest.fixture(scope="session")
def _fresh_template(tmp_path_factory):
    root = tmp_path_factory.mktemp("rlbench_template")
    return root, write_dataset(root, tasks=("stack_blocks",), episodes=3)


@pytest.fixture
def fresh_dataset(tmp_path, _fresh_template):
    """One task x three episodes in a fresh folder the test may damage."""
    template, episodes = _fresh_template
    shutil.copytree(template, tmp_path / "data")
    return tmp_path / "data", episodes
