"""The Retrieval tab's logic: a real MuJoCo scene, the expert planner, a scripted LLM."""

from __future__ import annotations

import json

import pytest

from dr_core.exceptions import DRError, SkillLabelError
from dr_core.retrieve import coverage_tokens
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
    _, _, diff = wb.build_prompt_view(ws, session)  # the edit cleared the ranking: it retrieves again
    _, _, diff = wb.build_prompt_view(ws, session)
    session.ablation = "bs"  # the ranking was made for sa-icl: Build prompt refuses it
    with pytest.raises(DRError, match="stale ranking .*configuration sa-icl; it is now bs.*press Retrieve"):
        wb.build_prompt_view(ws, session)
    wb.retrieve(ws, session)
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

    from tests.ui.conftest import ScriptedLLM

    view = ws.derive(ws.run.override(llm={"backend": "embedded"}))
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

    from dr_core.retrieve import DualLibraryRetriever

    retriever = DualLibraryRetriever([("Reach[lid]", "Close[lid]")])
    assert retriever.tokens_in_no_demo(["B:Reach->Close", "B:Close->Close", "V:Press"]) == [
        "B:Close->Close",
        "V:Press",
    ]


# -- the tab's state model: each stage knows what it was computed from ------------------------


def _sel(s, **changes):
    return wb.Selection(**{**s.selection().__dict__, **changes})


def test_a_new_scene_clears_what_the_old_one_derived_and_retrieve_needs_its_own_plan(ws):
    s = wb.RetrievalSession()
    wb.load_scene(ws, s, "turn_tap", 0, None)
    old_plan = wb.run_planner(ws, s)
    wb.retrieve(ws, s)
    wb.build_prompt_view(ws, s)
    wb.run_llm(ws, s)
    assert set(s.bases) == set(wb.STAGES) - {"whatif"}
    wb.load_scene(ws, s, "put_toilet_roll_on_stand", 0, None)
    assert s.plan == [] and s.ranking == [] and s.prompt is None and s.reply == "" and s.strip is None
    assert s.bases == {} and s.cleared.startswith(
        "cleared the S_hat, ranking, prompt and reply of turn_tap seed 0"
    )
    states = wb.status(ws, s, _sel(s, plan_text=""))
    assert (
        states["plan"].state == "empty"
        and "no plan for put_toilet_roll_on_stand seed 0 variation" in states["plan"].note
    )
    # Retrieve with an empty S_hat refuses (it used to rank with the old task's plan).
    with pytest.raises(DRError, match="no plan for put_toilet_roll_on_stand seed 0 .*yet: press Run planner"):
        wb.retrieve_for(ws, s, _sel(s, plan_text=""))
    assert s.ranking == [] and "no plan" in s.retrieve_error
    new_plan = wb.run_planner(ws, s)
    assert new_plan != old_plan
    rows, coverage = wb.retrieve_for(ws, s, _sel(s, plan_text=new_plan))
    assert rows and s.bases["ranking"].plan == tuple(str(x) for x in s.plan)


def test_a_changed_selection_marks_every_stage_stale_and_no_step_uses_them(ws):
    s = wb.RetrievalSession()
    wb.load_scene(ws, s, "turn_tap", 0, None)
    plan = wb.run_planner(ws, s)
    wb.retrieve(ws, s)
    wb.build_prompt_view(ws, s)
    other = _sel(s, task="put_toilet_roll_on_stand", variation=None)
    states = wb.status(ws, s, other)
    assert states["scene"].stale and "press Load scene" in states["scene"].note
    for st in ("plan", "ranking", "prompt"):
        assert states[st].stale and states[st].note.startswith(
            f"computed for {s.scene}; the selection is now"
        )
    for step in (
        lambda: wb.run_planner(ws, s, other),
        lambda: wb.retrieve_for(ws, s, other),
        lambda: wb.build_prompt_view(ws, s, sel=other),
        lambda: wb.run_llm(ws, s, other),
    ):
        with pytest.raises(DRError, match="the loaded scene is turn_tap seed 0 .* press Load scene"):
            step()
    assert s.prompt is not None and s.reply == ""  # nothing changed
    # The plan edited, the configuration or the excluded ids changed: the ranking is stale.
    for changes, why in (
        (
            {"plan_text": "Reach[tap_left], Grasp[tap_left]"},
            "S_hat now reads Reach[tap_left], Grasp[tap_left]",
        ),
        ({"plan_text": "Jump[a]"}, "the S_hat text no longer parses"),
        ({"ablation": "cdl"}, "configuration sa-icl; it is now cdl"),
        ({"exclude": (s.ranking[0][2],)}, f"the excluded ids are now {s.ranking[0][2]}"),
    ):
        sel = _sel(s, **changes)
        states = wb.status(ws, s, sel)
        assert states["ranking"].stale and why in states["ranking"].note, states["ranking"].note
        assert states["prompt"].stale
        with pytest.raises(
            DRError, match="Run LLM would use a stale ranking .*press Retrieve, then Build prompt"
        ):
            wb.run_llm(ws, s, sel)
    assert wb.status(ws, s, _sel(s, plan_text=plan))["prompt"].state == "current"


def test_slow_steps_report_their_stages(ws):
    s = wb.RetrievalSession()
    stages: list[str] = []
    with wb.running(s, "Load scene", stages.append):
        wb.load_scene(ws, s, "turn_tap", 0, None)
    wb.run_planner(ws, s)
    with wb.running(s, "Run LLM", stages.append) as job:
        assert s.job is job
        wb.run_llm(ws, s)  # no prompt yet: it retrieves and builds one first
    assert s.job is None
    text = "\n".join(stages)
    for stage in (
        "resetting turn_tap to seed 0",
        "building the predictor",
        "ranking ",
        "building the prompt",
        "asking scripted (script): prefill of",
        "placing the reply's actions",
    ):
        assert stage in text, text


def test_stop_cancels_the_llm_request_and_keeps_nothing(ws):
    import threading

    from dr_core.llm.base import BaseClient
    from dr_core.llm.exceptions import LLMCancelledError

    class Thinking(BaseClient):
        name, model = "slow", "thinking"

        def __init__(self):
            super().__init__()
            self.in_flight, self.cancelled = threading.Event(), threading.Event()
            self.thread = None

        def _generate(self, messages, settings, constraint):
            self.in_flight.set()
            self.cancelled.wait(timeout=60)
            raise LLMCancelledError("slow (thinking): request cancelled")

        def cancel(self, thread=None):
            self.thread = thread
            self.cancelled.set()
            return True

    s = wb.RetrievalSession()
    wb.load_scene(ws, s, "turn_tap", 0, None)
    wb.run_planner(ws, s)
    wb.build_prompt_view(ws, s)
    llm = Thinking()
    ws.use_llm(llm)
    errors: list[BaseException] = []

    def ask():
        try:
            with wb.running(s, "Run LLM"):
                wb.run_llm(ws, s)
        except BaseException as e:  # noqa: BLE001 - the thread's outcome, checked below
            errors.append(e)

    t = threading.Thread(target=ask)
    t.start()
    assert llm.in_flight.wait(timeout=60)
    assert wb.stop(s).startswith("**Stopped** Run LLM at: asking slow (thinking)")
    t.join(timeout=60)
    assert llm.thread == t.ident  # only the request of this step's thread
    assert len(errors) == 1 and isinstance(errors[0], wb.Cancelled), errors
    assert s.reply == "" and "reply" not in s.bases and s.job is None
    assert wb.stop(s) == "nothing is running"


def test_a_second_step_is_refused_while_one_runs(ws):
    s = wb.RetrievalSession()
    with wb.running(s, "Retrieve"):
        with pytest.raises(DRError, match="Retrieve is still running .*wait for it or press Stop"):
            with wb.running(s, "Run LLM"):
                pass


def test_the_heat_strip_explains_token_pieces():
    from ui import heat_strip

    cell = {
        "action": 0,
        "field": "ix",
        "value": 25,
        "start": 2,
        "end": 4,
        "prob": 0.6,
        "allowed": [-99, 99],
        "alternatives": [
            {"text": "25", "prob": 0.6, "inside": True},
            {"text": "2…", "prob": 0.2, "inside": True},
            {"text": "-…", "prob": 0.1, "inside": True},
        ],
        "tokens": ["2", "5"],
        "grammar_allowed_tokens": [],
        "grammar_mass": None,
    }
    out = heat_strip.render({"reply": "[[25]]", "integers": [cell], "note": ""})
    assert "a number that starts with 2 whose remaining digits were never decoded" in out
    assert "the start of a negative offset" in out
    assert 'title="a token piece: a number starting with 2' in out and 'title="a minus sign' in out
    assert '<div class="grid">' in out  # the grid scrolls inside its own box
    stale = heat_strip.render({"reply": "[[25]]", "integers": [cell], "note": ""}, stale="computed for x")
    assert "stale:</b> computed for x" in stale


def test_a_reply_taken_for_the_robot_must_be_current(ws, session):
    """The Real robot tab takes the Retrieval tab's reply only while its inputs still hold."""
    wb.run_planner(ws, session)
    wb.retrieve(ws, session)
    wb.build_prompt_view(ws, session)
    wb.run_llm(ws, session)
    assert wb.require_usable(ws, session, session.selection(), "reply", "Taking the reply") == "current"
    moved = _sel(session, seed=session.selection().seed + 1)
    with pytest.raises(DRError, match="Taking the reply would use a stale ranking .*the selection is now"):
        wb.require_usable(ws, session, moved, "reply", "Taking the reply")
    with pytest.raises(DRError, match="configuration sa-icl; it is now cdl"):
        wb.require_usable(ws, session, _sel(session, ablation="cdl"), "reply", "Taking the reply")


def test_a_steps_stage_line_tells_the_decoded_count_of_its_own_request():
    """Job.detail reads the count of the request this step's thread sent, not another's."""
    import threading

    class Counting:
        def __init__(self, thread):
            self.thread = thread

        def decode_progress(self, thread=None):
            return (37, 389) if thread == self.thread else None

    job = wb.Job("Run LLM")
    assert job.detail() == ""
    job.llms.append(Counting(threading.get_ident()))
    assert job.detail() == "decoded 37 of at most 389 tokens"
    job.llms[0].thread = -1  # another session's request
    assert job.detail() == ""
