"""The meta-training recipe: prompts as at inference, seen tasks only, leave-one-task-out."""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass

import pytest

from dr_core.actions import ActionCodec
from dr_core.data.store import load_library
from dr_core.training import RecipeError, TrainingRecipe, leave_one_task_out, training_episodes


@pytest.fixture(scope="module")
def library():
    from dr_core.data.paths import shipped_library_path

    return load_library(shipped_library_path())


@pytest.fixture(scope="module")
def demos(library):
    return list(library.demos)


@pytest.fixture(scope="module")
def codec(library):
    return library.codec  # the library's grid: its workspace is not RLBench's


def test_a_query_never_sees_its_own_task_nor_a_validation_task(demos, codec):
    recipe = TrainingRecipe(k_sim=3, k_cov=1, seed=1, validation_tasks=("turn_tap", "close_box"))
    eps = list(itertools.islice(training_episodes(demos, recipe, codec), 120))
    assert len(eps) == 120 and len({e.query_task for e in eps}) > 5
    for e in eps:
        assert e.query_task not in e.demo_tasks, e
        assert not {"turn_tap", "close_box"} & set(e.demo_tasks), e
        assert e.split == ("validation" if e.query_task in recipe.validation_tasks else "train")
        assert 1 <= len(e.demo_ids) <= 4 and e.system and e.user.startswith("Demonstration 1")


def test_the_target_is_the_experts_relative_steps_by_default(demos, codec):
    from dr_core.recompose.prompting.relative import demo_steps, step_line

    e = next(training_episodes(demos, TrainingRecipe(seed=0), codec))
    q = next(d for d in demos if d.id == e.query_demo)
    assert e.target == "\n".join(step_line(s.skill, s.action) for s in demo_steps(q, codec))
    assert e.target.splitlines()[0].startswith(str(q.skills[0]) + ": [")
    # The reply of the relative style: the grammar the embedded model decodes with at inference.
    from dr_core.llm.constraints import SkillActionConstraint

    assert SkillActionConstraint([str(s) for s in q.skills], upper=codec.upper).complies(e.target)
    assert "plan: " + ", ".join(str(s) for s in q.skills) in e.user


def test_targets_use_the_librarys_grid_and_keep_their_heights(demos, codec):
    """The library's workspace box is not RLBench's: on the default grid every height clips to
    voxel 0 and each Reach would be taught to go down onto its object."""
    from dr_core.recompose.prompting.relative import demo_steps

    def first_heights(c):
        return {demo_steps(d, c)[0].action[2] for d in demos[::20]}

    assert max(first_heights(codec)) >= 5
    assert first_heights(ActionCodec.rlbench()) == {0}  # what the wrong grid gives
    with pytest.raises(TypeError):
        next(training_episodes(demos, TrainingRecipe()))  # the codec must be given


def test_the_target_is_the_experts_discrete_actions_in_the_reply_format(demos, codec):
    e = next(training_episodes(demos, TrainingRecipe(seed=0, style="skill_augmented"), codec))
    q = next(d for d in demos if d.id == e.query_demo)
    expected = [list(codec.reencode(kf.action)) for kf in q.segments]
    assert json.loads(e.target) == expected
    assert all(len(a) == 7 for a in json.loads(e.target))
    # The query's plan is in the prompt, as the planner's S_hat is at inference.
    assert "plan: " + ", ".join(str(s) for s in q.skills) in e.user


def test_a_library_with_unseen_task_demos_is_refused(demos):
    @dataclass
    class Fake:
        task: str
        id: str = "x"

    with pytest.raises(RecipeError, match="unseen task\\(s\\) close_fridge"):
        leave_one_task_out([*demos[:3], Fake("close_fridge")])
    with pytest.raises(RecipeError, match="unseen task"):
        next(training_episodes([*demos[:3], Fake("close_fridge")], TrainingRecipe(), ActionCodec.rlbench()))


def test_bad_recipes_name_what_is_valid(demos):
    with pytest.raises(RecipeError, match="valid: skill_augmented, xicm"):
        TrainingRecipe(style="fancy")
    with pytest.raises(RecipeError, match="unknown retrieval setting"):
        TrainingRecipe(retrieval={"k_dyn": 3})
    with pytest.raises(RecipeError, match="no labelled demos"):
        next(
            training_episodes(
                demos, TrainingRecipe(validation_tasks=("close_fridge",)), ActionCodec.rlbench()
            )
        )
