"""Greedy replies answered from memory; sampled ones always asked."""

from __future__ import annotations

import pytest

from dr_core.actions import ActionCodec
from dr_core.llm import (
    ActionListConstraint,
    Completion,
    ConstraintFailedError,
    GenerationSettings,
    system_user,
)
from dr_core.llm.memo import MemoClient

UPPER = ActionCodec.rlbench().upper  # the paper's RLBench grid: positions 0..99, angles 0..71


class Counting:
    name, model = "fake", "m"

    def __init__(self, fail: bool = False):
        self.calls = 0
        self.fail = fail

    def complete(self, messages, settings=None, constraint=None):
        self.calls += 1
        if self.fail:
            raise ConstraintFailedError("no valid reply", attempts=[("x", "bad")], completions=[])
        return Completion(
            text=f"[[1, 2, 3, 4, 5, 6, {self.calls % 2}]]",
            model="m",
            backend="fake",
            latency_s=1.0,
            prefill_s=0.6,
        )


MSGS = system_user("sys", "user")


def test_a_greedy_request_under_another_seed_is_answered_once():
    inner = Counting()
    memo = MemoClient(inner)
    a = memo.complete(MSGS, GenerationSettings(temperature=0.0, seed=0))
    b = memo.complete(MSGS, GenerationSettings(temperature=0.0, seed=2))
    assert inner.calls == 1 and memo.hits == 1
    assert b.text == a.text and b.replayed and b.latency_s == 0.0 and not a.replayed
    assert (a.prefill_s, b.prefill_s) == (0.6, 0.0)  # a memo hit costs no prefill either
    memo.complete(system_user("sys", "other"), GenerationSettings(temperature=0.0))
    another_grammar = ActionListConstraint(upper=UPPER)
    memo.complete(MSGS, GenerationSettings(temperature=0.0), another_grammar)
    assert inner.calls == 3


def test_sampled_requests_always_reach_the_model():
    inner = Counting()
    memo = MemoClient(inner)
    for seed in (0, 0, 1):
        memo.complete(MSGS, GenerationSettings(temperature=0.7, seed=seed))
    assert inner.calls == 3 and memo.hits == 0


def test_failures_are_remembered_and_the_memo_is_bounded():
    inner = Counting(fail=True)
    memo = MemoClient(inner, capacity=1)
    for _ in range(2):
        with pytest.raises(ConstraintFailedError, match="no valid reply"):
            memo.complete(MSGS, GenerationSettings(temperature=0.0))
    assert inner.calls == 1
    with pytest.raises(ConstraintFailedError):
        memo.complete(system_user("sys", "b"), GenerationSettings(temperature=0.0))
    with pytest.raises(ConstraintFailedError):
        memo.complete(MSGS, GenerationSettings(temperature=0.0))  # evicted: asked again
    assert inner.calls == 3
