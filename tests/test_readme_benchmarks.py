"""The README's benchmark commands run as written, with small limits (see tests/test_readme.py)."""

from __future__ import annotations

import pytest

from tests.test_readme import ROOT, run_readme_command, runnable_commands


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    d = tmp_path_factory.mktemp("readme-benchmarks")
    (d / "assets").symlink_to(ROOT / "assets")
    (d / "benchmarks").symlink_to(ROOT / "benchmarks")
    return d


def test_the_readme_has_benchmark_commands():
    assert len(runnable_commands(benchmarks=True)) >= 10


@pytest.mark.slow
@pytest.mark.parametrize("cmd", runnable_commands(benchmarks=True))
def test_readme_benchmark_runs(cmd, scratch):
    run_readme_command(cmd, scratch)
