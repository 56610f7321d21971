"""The rollout runner on the real MuJoCo suite."""

from __future__ import annotations

import threading

import pytest

pytest.importorskip("mujoco")

from dr_core.envs import make_env  # noqa: E402
from dr_core.exceptions import DRError  # noqa: E402
from dr_core.recompose.predictors import Decision, DecisionTrace  # noqa: E402
from dr_core.rollout import run_episode  # noqa: E402


class Scripted:
    """A predictor that replays fixed 7-int actions (the runner is what is under test)."""

    name = "scripted"

    def __init__(self, codec, batches):
        self.codec = codec
        self.batches = list(batches)
        self.queries = []

    def predict(self, query):
        self.queries.append(query)
        actions = self.batches.pop(0) if self.batches else ()
        return Decision(
            actions=tuple(actions),
            trace=DecisionTrace(predictor=self.name, actions=tuple(actions)),
            failure="" if actions else "parse_failure",
        )


@pytest.fixture
def env():
    e = make_env("close_drawer", render=False)
    yield e
    e.close()


def hover(env, dz=0.3):
    _, obs = env.reset(seed=0)
    p = obs.gripper_pose
    return env.codec.encode((p.position[0], p.position[1], dz), p.quat_wxyz, obs.gripper_open)


def test_requery_when_the_queue_empties_and_step_limit(env):
    a = hover(env)
    pred = Scripted(env.codec, [[a, a], [a]] + [[a]] * 10)
    res = run_episode(env, pred, seed=0, max_steps=4)
    assert res.outcome == "step_limit" and len(res.steps) == 4 and not res.success
    assert [q.step for q in pred.queries] == [0, 2, 3]  # re-queried only when the queue was empty
    assert [s.decision for s in res.steps] == [0, 0, 1, 2]
    assert all(s.status == "ok" for s in res.steps)
    assert res.instruction and res.to_dict()["steps"][0]["action"] == list(a)


class RenderLog:
    """The env, with the ``render`` argument of each step written down."""

    def __init__(self, env):
        self.env, self.renders = env, []

    def __getattr__(self, name):
        return getattr(self.env, name)

    def step(self, action, *, render=None):
        self.renders.append(render)
        return self.env.step(action, render=render)


def test_only_observations_that_a_decision_or_a_live_view_reads_are_rendered(env):
    a = hover(env)
    log = RenderLog(env)
    run_episode(log, Scripted(env.codec, [[a, a, a], [a]]), seed=0, max_steps=4)
    assert log.renders == [False, False, None, None]  # the 3rd and 4th steps' images are read
    log.renders.clear()
    run_episode(log, Scripted(env.codec, [[a, a, a]]), seed=0, max_steps=3, on_step=lambda r, o: None)
    assert log.renders == [None, None, None]


def test_requery_every_k(env):
    a = hover(env)
    pred = Scripted(env.codec, [[a, a, a]] * 5)
    res = run_episode(env, pred, seed=0, max_steps=3, requery_every=1)
    assert len(pred.queries) == 3 and len(res.steps) == 3
    with pytest.raises(DRError, match="requery_every must be >= 1"):
        run_episode(env, pred, seed=0, requery_every=0)


def test_no_action_ends_the_episode_with_the_reason(env):
    res = run_episode(env, Scripted(env.codec, []), seed=0)
    assert res.outcome == "parse_failure" and res.steps == ()


def test_unreachable_target_ends_with_the_failure_reason(env):
    hover(env)
    far = (99, 99, 0, 0, 0, 0, 1)  # the far corner of the workspace, at table height
    res = run_episode(env, Scripted(env.codec, [[far]]), seed=0)
    assert not res.success and res.outcome in ("unreachable", "collision", "blocked")
    assert res.steps[-1].status == res.outcome and res.reason


def test_stop_event(env):
    a = hover(env)
    stop = threading.Event()
    steps = []

    def on_step(record, obs):
        steps.append(record)
        stop.set()  # the user pressed stop during the first step

    res = run_episode(env, Scripted(env.codec, [[a, a, a]]), seed=0, stop=stop, on_step=on_step)
    assert res.outcome == "stopped" and len(res.steps) == 1 and len(steps) == 1


def test_a_step_ended_by_episode_stopped_ends_the_episode_as_stopped(env):
    """A tick hook that raises EpisodeStopped (the dashboard's Stop) cuts the step in progress;
    the stages are reported as the episode goes."""
    from dr_core.rollout import EpisodeStopped

    a, far = hover(env), hover(env, dz=0.1)
    stages = []

    def tick(sim, *_):
        if env.steps_taken >= 2:
            raise EpisodeStopped("stopped during step 2")

    env.controller.hooks.append(tick)
    res = run_episode(
        env, Scripted(env.codec, [[far, a, a]]), seed=0, on_stage=lambda s, k: stages.append((s, k))
    )
    assert res.outcome == "stopped" and len(res.steps) == 1 and "during step 2" in res.reason
    assert stages == [("reset", 0), ("deciding", 1), ("stepping", 1), ("stepping", 2)]
