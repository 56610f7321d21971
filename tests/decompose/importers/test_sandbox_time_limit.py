"""The import sandbox's time limit is one total per episode, and its message says what happened.

Episodes whose ``low_dim_obs.pkl`` spins (tests/security/payloads.py's CPU bomb: within every
size cap, minutes of CPU) are imported under a 2 s limit. The parent's waits are recorded by
wrapping its end of the pipe, so the checks look at what the sandbox allowed, not at a clock.
"""

from __future__ import annotations

import re

import pytest

from dr_core.decompose.importers import RLBenchImportConfig, find_episodes, import_rlbench
from dr_core.decompose.importers.exceptions import RLBenchImportError
from dr_core.decompose.importers.sandbox import ImportSandbox, SandboxLimits
from tests.rlbench_fixture import write_dataset
from tests.security.payloads import CPU_BOMBS

LIMIT = 2.0
START = 120.0  # the child's start-up limit: never added to an episode's time
SPIN = CPU_BOMBS["set_of_range_rebuilt"][0]


class _RecordedConn:
    """The parent's end of the pipe, recording each wait (``poll``'s timeout) in order."""

    def __init__(self, conn, waits):
        self._conn, self._waits = conn, waits

    def poll(self, timeout=0.0):
        self._waits.append(timeout)
        return self._conn.poll(timeout)

    def __getattr__(self, name):
        return getattr(self._conn, name)


class _RecordingContext:
    def __init__(self, ctx, waits):
        self._ctx, self._waits = ctx, waits

    def Pipe(self, duplex=True):  # noqa: N802 - multiprocessing's name
        parent, child = self._ctx.Pipe(duplex=duplex)
        self._waits.append("start")
        return _RecordedConn(parent, self._waits), child

    def __getattr__(self, name):
        return getattr(self._ctx, name)


@pytest.fixture
def spinning_dataset(tmp_path):
    """Episodes 0 and 1 spin (the first one of a fresh child, and the one after a kill); 2 is good."""
    root = tmp_path / "data"
    write_dataset(root, episodes=3, size=16)
    for e in (0, 1):
        (root / f"stack_blocks/all_variations/episodes/episode{e}/low_dim_obs.pkl").write_bytes(SPIN)
    return root


def test_a_spinning_episode_is_ended_once_at_the_per_episode_limit(spinning_dataset):
    waits: list = []
    box = ImportSandbox(
        RLBenchImportConfig(), SandboxLimits(seconds_per_episode=LIMIT, start_timeout_s=START)
    )
    box._ctx = _RecordingContext(box._ctx, waits)
    refs = find_episodes(spinning_dataset)
    outcomes = []
    with box:
        for ref in refs:
            try:
                box.import_episode(ref)
                outcomes.append("imported")
            except RLBenchImportError as e:
                outcomes.append(str(e))
                spent = float(re.search(r"stopped after ([0-9.]+) s", str(e)).group(1))
                assert spent == pytest.approx(box.last.seconds, abs=0.06)
    assert outcomes[2] == "imported"
    for message in outcomes[:2]:
        assert message.startswith(
            f"reading the episode took longer than {LIMIT:g} s, the import's time limit per episode "
            "(stopped after "
        )
    # Each episode: a fresh child gets the start-up limit to say it is ready, then the episode
    # gets the time limit once, in all; a killed child is replaced once, the episode not retried.
    assert waits == ["start", START, LIMIT, "start", START, LIMIT, "start", START, LIMIT]
    assert box.starts == 3


def test_a_batch_import_reports_the_limit_once_per_spinning_episode(spinning_dataset):
    report = import_rlbench(
        spinning_dataset, sandbox=SandboxLimits(seconds_per_episode=LIMIT, start_timeout_s=START)
    )
    assert [d.id for d in report.demos] == ["rlbench-stack_blocks-var0-ep2"]
    assert [e.episode for e in report.errors] == [0, 1]
    assert all(
        "took longer than 2 s, the import's time limit per episode" in e.message for e in report.errors
    )


def test_a_child_that_does_not_start_in_time_is_a_clear_error(tmp_path):
    root = tmp_path / "data"
    write_dataset(root, episodes=1, size=16)
    with ImportSandbox(RLBenchImportConfig(), SandboxLimits(start_timeout_s=0.001)) as box:
        with pytest.raises(RLBenchImportError, match=r"did not start within 0.001 s \(its start-up limit"):
            box.import_episode(find_episodes(root)[0])
