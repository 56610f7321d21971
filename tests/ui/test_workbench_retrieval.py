"""The Retrieval tab's logic: a real MuJoCo scene, the expert planner, a scripted LLM."""

from __future__ import annotations

import json

import pytest

from dr_core.exceptions import DRError, SkillLabelError
from dr_core.retrieval import coverage_tokens
from dr_core.workbench import retrieval as wb

pytest.importorskip("mujoco")


@pytest.fixture
def session(ws):
    from dr_core.envs import task_names

    s = wb.RetrievalSession()
    image = wb.load_scene(ws, s, task_names("unseen")[0], 3, None)
    assert image is not None and image.ndim == 3
    return s


def test_needs_a_scene_first(ws):
    with pytest.raises(DRError, match="load a query scene first"):
        wb.retrieve(ws, wb.RetrievalSession())


def test_plan_rank_prompt_and_llm(ws, session):
    plan = wb.run_planner(ws, session)
    assert plan and session.plan_source == "expert"
    rows, coverage = wb.retrieve(ws, session)
    assert len(rows) == min(20, len(ws.demos())) or rows
    assert rows[0][0] == 1 and rows[0][1] == "dynamic"
    assert set(coverage) == {
        "plan tokens",
        "gap after the dynamic library",
        "coverage picks",
        "gap after the coverage library",
        "gap tokens in no library demo",
    }
    held = set().union(*(coverage_tokens(d.skills) for d in ws.demos()))
    assert all(t not in held for t in coverage["gap tokens in no library demo"])
    assert set(coverage["gap tokens in no library demo"]) <= set(coverage["gap after the dynamic library"])
    text, tokens, diff = wb.build_prompt_view(ws, session)
    assert text.startswith("You control a Franka Panda") and "plan: " + plan in text
    assert tokens[-1][0] == "total" and tokens[-1][1] == sum(n for _, n in tokens[:-1])
    assert diff.startswith("(first run")
    _, _, diff2 = wb.build_prompt_view(ws, session)
    assert diff2 == "(identical to the previous run)"
    reply, report, actions = wb.run_llm(ws, session)
    assert reply.startswith("[[60, 40, 30") and report.startswith("2 action(s), 0 error(s)")
    n = len(session.plan)  # the report compares the action count with the plan's length
    assert (f"plan_mismatch: 2 action(s) against a {n}-skill plan" in report) == (n != 2)
    assert actions[0][1] == "[60, 40, 30, 0, 36, 36, 1]" and actions[0][3]  # the expert's action beside it
    trace = json.loads(json.dumps(session.trace()))
    assert trace["prompt"]["sections"][0]["name"] == "system" and trace["reply"] == reply


def test_edit_plan_exclude_and_pin(ws, session):
    wb.run_planner(ws, session)
    rows, _ = wb.retrieve(ws, session)
    top = rows[0][2]
    last = ws.demos()[-1].id
    session.exclude, session.pin = {top}, [last]
    rows, _ = wb.retrieve(ws, session)
    ids = [r[2] for r in rows]
    assert top not in ids and ids[0] == last and rows[0][8] == "pinned"
    with pytest.raises(SkillLabelError, match="plan step 1"):
        wb.set_plan(session, "Jump[a]")
    wb.set_plan(session, "Reach[red_block], Grasp[red_block]")
    assert session.plan_source == "given" and len(session.plan) == 2
    _, _, diff = wb.build_prompt_view(ws, session)
    _, _, diff = wb.build_prompt_view(ws, session)
    session.ablation = "bs"
    text, _, diff = wb.build_prompt_view(ws, session)
    assert "skill-action pairs" not in text


def test_llm_failure_is_reported_not_raised(ws, session):
    from tests.ui.conftest import ScriptedLLM  # noqa: F401 - same double, other replies

    ws.use_llm(ScriptedLLM(["sorry, I cannot"]))
    wb.run_planner(ws, session)
    reply, report, actions = wb.run_llm(ws, session)
    assert "LLM error" in report and "no_list" in report and reply == "sorry, I cannot"


def test_a_failed_retrieve_clears_the_stale_state_and_says_why(ws, session):
    plan = wb.run_planner(ws, session)
    wb.retrieve_edited(ws, session, plan, [], [], "sa-icl")
    wb.build_prompt_view(ws, session)
    assert session.prompt is not None
    with pytest.raises(SkillLabelError, match="plan step 1"):
        wb.retrieve_edited(ws, session, "Jump[a]", [], [], "sa-icl")
    assert session.retrieval is None and session.prompt is None and session.retrieve_error
    for step in (wb.build_prompt_view, wb.run_llm):  # neither may use the old ranking or plan
        with pytest.raises(DRError, match="the last Retrieve failed .*plan step 1"):
            step(ws, session)
    wb.retrieve_edited(ws, session, "Reach[red_block], Grasp[red_block]", [], [], "sa-icl")
    text, _, _ = wb.build_prompt_view(ws, session)
    assert not session.retrieve_error and "Reach[red_block], Grasp[red_block]" in text


class _ProbLLM:
    """A chat model with token probabilities whose reply changes when the prompt does: the
    what-if must show the new reply beside the old one."""

    def __new__(cls):
        from dr_core.llm.base import BaseClient, Completion
        from dr_core.llm.logprobs import TokenAlternative, TokenLogprobs

        class _Client(BaseClient):
            name, model = "scripted-probs", "script"

            first_user = None

            def _generate(self, messages, settings, constraint):
                user = messages[-1].content
                self.first_user = self.first_user or user
                ix = 60 if user == self.first_user else 61  # the edited prompt gets another reply
                text = f"[[{ix}, 40, 30, 0, 36, 36, 1]]"
                lp = None
                if settings.top_logprobs:
                    alts = lambda ch: (TokenAlternative(ch, -0.2, True), TokenAlternative("9", -2.0, False))  # noqa: E731
                    lp = tuple(TokenLogprobs(ch, -0.2, alts(ch), i) for i, ch in enumerate(text))
                return Completion(text=text, model=self.model, backend=self.name, logprobs=lp)

        return _Client()


def test_heat_strip_and_what_if(ws, session):
    from ui import heat_strip

    ws.use_llm(_ProbLLM())
    wb.run_planner(ws, session)
    wb.build_prompt_view(ws, session)
    wb.run_llm(ws, session)
    strip = session.strip
    assert [i["value"] for i in strip["integers"]] == [60, 40, 30, 0, 36, 36, 1]
    ix = strip["integers"][0]
    assert ix["field"] == "ix" and ix["allowed"] == [0, 99] and ix["tokens"] == ["6", "0"]
    assert abs(ix["prob"] - 0.67032) < 1e-3  # two tokens at p = e^-0.2 each
    assert [a["text"] for a in ix["alternatives"]][:1] == ["60"]
    nine = {"text": "9", "prob": pytest.approx(0.135, abs=1e-3), "inside": False}  # gripper 9: out of 0..1
    assert strip["integers"][6]["alternatives"][-1] == nine
    html = heat_strip.render(strip)
    assert "allowed 0..99" in html and "✗" in html and ">60</span>" in html
    system, user = wb.whatif_text(session, ["demo 1"])
    assert system == session.prompt.system and len(user) < len(session.prompt.user)
    with pytest.raises(DRError, match="no demo section demo 99 .*valid: demo 1"):
        wb.whatif_text(session, ["demo 99"])
    w = wb.run_whatif(ws, session, system, user)
    assert w["before"] is strip and w["after"]["integers"][0]["value"] == 61
    assert w["changed"] == [[1, "ix", 60, 61]] and session.trace()["whatif"]["reply"] == w["reply"]
    no_probs = wb.heat_strip(session.strip and None, "", (99,) * 7)
    assert "no completion" in no_probs["note"]


def test_the_embedded_models_relative_reply_is_placed_in_the_scene(ws, session):
    """On the embedded model the tab shows the compact prompt, the reply's offsets, and the
    actions they make in this scene (what a rollout would execute)."""
    from dataclasses import replace

    from tests.ui.conftest import ScriptedLLM

    view = ws.derive(backends=replace(ws.backends, llm={"backend": "embedded"}))
    wb.run_planner(view, session)
    wb.retrieve(view, session)
    first = session.plan[0]
    lines = [f"{sk}: [0, 0, {5 if k == 0 else 0}, 0, 36, 36, 1]" for k, sk in enumerate(session.plan)]
    view.use_llm(ScriptedLLM(["\n".join(lines)]))
    text, _, _ = wb.build_prompt_view(view, session)
    assert session.prompt.style == "relative" and "Demonstration 1: " in text
    reply, report, rows = wb.run_llm(view, session)
    assert reply.startswith(f"{first}: [0, 0, 5") and "0 error(s)" in report
    anchor = first.objects[-1]
    voxel = ws.codec.voxelize([session.observation.objects[anchor].position])[0]
    assert json.loads(rows[0][1])[:3] == [int(voxel[0]), int(voxel[1]), int(voxel[2]) + 5]


def test_the_coverage_view_names_gap_tokens_no_demo_holds():
    """Why the coverage-aware library can leave a gap open: no library demo has the token."""

    from dr_core.retrieval import DualLibraryRetriever

    retriever = DualLibraryRetriever([("Reach[lid]", "Close[lid]")])
    assert retriever.tokens_in_no_demo(["B:Reach->Close", "B:Close->Close", "V:Press"]) == [
        "B:Close->Close",
        "V:Press",
    ]
