"""The LLM-free recomposer re-targets demo skill-action pairs to the query scene."""

from __future__ import annotations

import numpy as np

from dr_core.recompose.predictors import FixedPlanner, PredictorQuery, RetargetBaseline

PLAN = ["Reach[red_block]", "Grasp[red_block]", "Move[red_block, plate]", "Release[red_block]"]


def test_object_relative_offsets(library, query_obs):
    rec = RetargetBaseline(library, FixedPlanner(PLAN))
    d = rec.predict(PredictorQuery(instruction="put the red block on the plate", observation=query_obs))
    assert d.ok and d.trace.skills == tuple(PLAN)
    pos = np.array([library.codec.decode(a)[0] for a in d.actions])
    half_voxel = np.linalg.norm(library.codec.resolution) / 2
    expected = np.array(
        [
            (0.2, -0.1, 0.9),  # 10 cm above the block, as in the demos
            (0.2, -0.1, 0.8),  # at the block
            (0.0, 0.3, 0.95),  # 15 cm above the plate (the demo's bin offset, moved to the plate)
            (0.0, 0.3, 0.95),  # release in place: relative to the previous action, block in hand
        ]
    )
    assert np.all(np.linalg.norm(pos - expected, axis=1) <= 2 * half_voxel)
    grippers = [a[6] for a in d.actions]
    assert grippers == [1, 0, 0, 1]
    assert [p["label"] for p in d.trace.retrieval["pairs"]][:2] == ["Reach[red_block]", "Grasp[red_block]"]


def test_missing_skills_are_noted_not_invented(library, query_obs):
    rec = RetargetBaseline(library, FixedPlanner(["Reach[red_block]", "Pour[red_block, plate]"]))
    d = rec.predict(PredictorQuery(instruction="pour", observation=query_obs))
    assert len(d.actions) == 1
    assert any("no demo in the library has a Pour segment" in n for n in d.trace.notes)


def test_unknown_object_falls_back_to_relative_motion(library, query_obs):
    rec = RetargetBaseline(library, FixedPlanner(["Reach[button]", "Press[button]"]))
    d = rec.predict(PredictorQuery(instruction="press", observation=query_obs))
    assert len(d.actions) == 2
    assert any("'button' is not in the scene" in n for n in d.trace.notes)
