"""The README's benchmark commands run as written, with small limits (see tests/test_readme.py)."""

from __future__ import annotations

import pytest

from tests.test_readme import make_scratch, run_readme_command, runnable_commands


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return make_scratch(tmp_path_factory, "readme-benchmarks")


def test_the_readme_has_benchmark_commands():
    assert len(runnable_commands(benchmarks=True)) >= 10


@pytest.mark.slow
@pytest.mark.parametrize("cmd", runnable_commands(benchmarks=True))
def test_readme_benchmark_runs(cmd, scratch):
    run_readme_command(cmd, scratch)
