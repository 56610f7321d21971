"""The planner's examples come from the library: nearest demos by instruction and scene, with
their labels; compound instructions are planned clause by clause."""

from __future__ import annotations

from dr_core.actions import ActionCodec
from dr_core.llm import BaseClient, Completion
from dr_core.retrieve.planner import PlanExampleIndex, PlanningAgent, SceneState
from dr_core.retrieve.planner.agent import mention_order
from dr_core.retrieve.planner.clauses import split_clauses

CODEC = ActionCodec.rlbench()  # the paper's RLBench grid: the scenes' positions are voxelised on it

VERBS = {"open", "put", "push", "pick", "close", "stack"}


def _demo(make_demo, demo_id, *, instruction, task, labels, objects):
    scene = {n: (0.1 + 0.1 * i, 0.0, 0.8) for i, n in enumerate(objects)}
    return make_demo(labels, demo_id=demo_id, task=task, instruction=instruction, scene=scene)


def _demos(make_demo):
    return [
        _demo(
            make_demo,
            "put-red",
            instruction="put the red block in the bin",
            task="put_block_in_bin",
            labels=["Reach[red_block]", "Grasp[red_block]", "Move[red_block, bin]", "Release[red_block]"],
            objects=("red_block", "bin"),
        ),
        _demo(
            make_demo,
            "open",
            instruction="open the drawer",
            task="open_drawer",
            labels=["Reach[drawer_handle]", "Grasp[drawer_handle]", "Open[drawer]", "Release[drawer_handle]"],
            objects=("drawer", "drawer_handle", "cabinet"),
        ),
        _demo(
            make_demo,
            "press",
            instruction="push the red button",
            task="push_buttons",
            labels=["Reach[red_button]", "Press[red_button]"],
            objects=("red_button", "blue_button"),
        ),
        _demo(
            make_demo,
            "half",
            instruction="close the box",
            task="close_box",
            labels=["Reach[box_lid]", None],
            objects=("box", "box_lid"),
        ),
    ]


class Echo(BaseClient):
    """Replies with the last example's plan re-targeted to the query's first listed object."""

    name, model = "echo", "echo"

    def __init__(self):
        super().__init__()
        self.requests = []

    def _generate(self, messages, settings, constraint):
        self.requests.append(messages)
        first = messages[-1].content.split("\n- ", 1)[1].split(":", 1)[0]
        return Completion(text=f"Reach[{first}], Press[{first}]", model=self.model, backend=self.name)


def test_index_keeps_only_fully_labelled_demos_and_ranks_by_instruction_and_scene(make_demo):
    index = PlanExampleIndex.from_demos(_demos(make_demo))
    assert [e.demo_id for e in index.examples] == ["put-red", "open", "press"]  # "half" has a gap
    near = index.nearest("put the green block in the bin", ["green_block", "bin"], k=2)
    assert near[-1].demo_id == "put-red"  # the nearest sits right before the query
    assert near[-1].plan[-1] == "Release[red_block]" and near[-1].score > near[0].score
    assert index.verbs == {"put", "open", "push"}


def test_the_planner_shows_the_nearest_demos_as_chat_turns_with_their_labels(make_demo):
    llm = Echo()
    agent = PlanningAgent(
        llm, examples=PlanExampleIndex.from_demos(_demos(make_demo)), num_examples=2, codec=CODEC
    )
    scene = SceneState(
        objects={"blue_button": (0.1, 0, 0.8), "green_button": (0.2, 0, 0.8)}, gripper_open=True
    )
    plan = agent.plan("push the green button", scene)
    msgs = llm.requests[0]
    assert [m.role for m in msgs] == ["system", "user", "assistant", "user", "assistant", "user"]
    assert msgs[-2].content == "Reach[red_button], Press[red_button]"  # the library's own labels
    assert "Example:" not in msgs[0].content  # no hand-written example when the library gives some
    # the object the instruction names is listed first
    assert msgs[-1].content.index("green_button") < msgs[-1].content.index("blue_button")
    assert [str(x) for x in plan] == ["Reach[green_button]", "Press[green_button]"]
    assert plan.examples[-1]["demo_id"] == "press" and agent.last_plan is plan
    assert plan.summary()["examples"] == [e["demo_id"] for e in plan.examples]


def test_without_a_library_the_fixed_example_follows_library_conventions():
    from dr_core.retrieve.planner.agent import EXAMPLE

    assert "Move[cube, bowl], Insert[cube, bowl], Release[cube]" in EXAMPLE
    assert "Move[cube, bowl], Release[cube]" not in EXAMPLE  # a bigram no shipped demo has


def test_compound_instructions_are_cut_into_clauses():
    assert split_clauses("open the drawer and put the red block in it", VERBS) == [
        "open the drawer",
        "put the red block in the drawer",
    ]
    assert split_clauses("press the red button, then the green button", VERBS) == [
        "press the red button",
        "press the green button",
    ]
    assert split_clauses("put the red block and then the green block in the bin", VERBS) == [
        "put the red block in the bin",
        "put the green block in the bin",
    ]
    for whole in (
        "pick up the red block and lift it",
        "stack the red cup on the blue cup",
        "close the drawer",
    ):
        assert split_clauses(whole, VERBS) == [whole]


def test_each_clause_is_planned_with_its_own_examples_and_the_plans_joined(make_demo):
    llm = Echo()
    agent = PlanningAgent(llm, examples=PlanExampleIndex.from_demos(_demos(make_demo)), codec=CODEC)
    scene = SceneState(
        objects={"red_button": (0.1, 0, 0.8), "green_button": (0.2, 0, 0.8)}, gripper_open=True
    )
    plan = agent.plan("push the red button, then the green button", scene)
    assert len(llm.requests) == 2 and plan.clauses == ("push the red button", "push the green button")
    assert [str(x) for x in plan] == [
        "Reach[red_button]",
        "Press[red_button]",
        "Reach[green_button]",
        "Press[green_button]",
    ]


def test_mention_order():
    assert mention_order(["bin", "blue_cup", "red_cup"], "put the red cup in the bin") == [
        "red_cup",
        "bin",
        "blue_cup",
    ]
