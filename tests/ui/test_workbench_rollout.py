"""The Rollout tab's runner: the episode's instruction and variation up front, and the oracle
plan following the variation (labelled as the oracle plan)."""

from __future__ import annotations

import pytest

pytest.importorskip("mujoco")


@pytest.mark.parametrize("variation", [0, 1])
def test_a_rollout_shows_its_instruction_and_plans_for_its_variation(ws, variation):
    from dr_core.workbench.rollout import RolloutRunner

    job = RolloutRunner(ws).start("put_block_on_plate", 0, "recompose", max_steps=1, variation=variation)
    job.thread.join(timeout=120)
    assert job.variation == variation and job.plan_source == "oracle plan"
    block = job.instruction.split("put the ")[1].split(" on")[0].replace(" ", "_")
    assert f"**Instruction:** {job.instruction}" in job.header() and "**oracle plan**" in job.header()
    assert job.result is not None, job.error
    assert job.result.decisions[0].trace.plan[0] == f"Reach[{block}]"


def test_without_a_variation_the_seed_draws_it(ws):
    from dr_core.workbench.rollout import RolloutRunner

    for seed in (1, 2, 3):
        job = RolloutRunner(ws).start("put_block_on_plate", seed, "recompose", max_steps=1)
        job.thread.join(timeout=120)
        block = job.instruction.split("put the ")[1].split(" on")[0].replace(" ", "_")
        assert job.result.decisions[0].trace.plan[0] == f"Reach[{block}]"
