"""Embedded LLM figures: valid-reply rate with and without constrained decoding, and decision
latency with and without prefix KV-cache reuse.

    python benchmarks/bench_llm.py                 # 10 prompts each, ~5 minutes on 2 CPU cores
    python benchmarks/bench_llm.py --n 4 --steps 3 # quicker
    python benchmarks/bench_llm.py --json out.json

A reply is "valid" when it parses as 1..max_actions lists of 7 in-range ints (the predictor's
action grammar); "strict" also requires nothing but the list in the reply.
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dr_core.actions import ActionCodec  # noqa: E402
from dr_core.llm import ActionListConstraint, ConstraintViolation, GenerationSettings, system_user  # noqa: E402
from dr_core.llm.embedded import EmbeddedLLM  # noqa: E402

CODEC = ActionCodec.rlbench()  # the paper's RLBench grid: the synthetic demos' actions are on it

SYSTEM = (
    "You are a Franka Panda robot arm with a parallel gripper. Each demonstration is written as "
    "[task_instruction, observation] > [7-dim action_1, ..., action_N], where an action is "
    "[ix, iy, iz, iroll, ipitch, iyaw, gripper]: voxel indices 0..99, rotation bins 0..71, "
    "gripper 1 = open, 0 = closed. Given a new instruction and observation, output only the "
    "action list, nothing else."
)
TASKS = [
    ("pick up the {o}", ["red_block", "blue_cube", "green_cup", "yellow_ball"]),
    ("put the {o} in the drawer", ["spoon", "apple", "toy_car"]),
    ("push the {o} to the left", ["box", "mug", "sponge"]),
]


def make_demo(rng: random.Random) -> tuple[str, str]:
    """One synthetic demo: an observation and a pick-like action list in the codec's ranges."""
    template, objs = rng.choice(TASKS)
    obj = rng.choice(objs)
    x, y, z = rng.randint(20, 80), rng.randint(20, 80), rng.randint(0, 10)
    yaw = rng.randint(0, 71)
    acts = [[x, y, z + 15, 0, 36, yaw, 1], [x, y, z + 2, 0, 36, yaw, 1], [x, y, z + 2, 0, 36, yaw, 0],
            [x, y, z + 20, 0, 36, yaw, 0]]  # fmt: skip
    obs = f"[{template.format(o=obj)}, {{{obj}: [{x}, {y}, {z}]}}]"
    return obs, json.dumps(acts)


def prompts(n: int, k_demos: int, seed: int = 42) -> list[tuple[str, str]]:
    """(system incl. demos, query) pairs; the demos are shared so the prefix is reusable."""
    rng = random.Random(seed)
    demos = "\n".join(f"{o} > {a}" for o, a in (make_demo(rng) for _ in range(k_demos)))
    out = []
    for _ in range(n):
        q, _ = make_demo(rng)
        out.append((SYSTEM + "\n\nDemonstrations:\n" + demos, q + " >"))
    return out


def validity(llm: EmbeddedLLM, items, settings: GenerationSettings, max_actions: int) -> dict:
    lenient = ActionListConstraint(max_actions=max_actions, upper=CODEC.upper)
    strict = ActionListConstraint(max_actions=max_actions, upper=CODEC.upper, lenient=False)
    res = {}
    for mode in ("unconstrained", "constrained"):
        ok = ok_strict = 0
        times, samples = [], []
        for system, user in items:
            t = time.perf_counter()
            c = llm.complete(system_user(system, user), settings, lenient if mode == "constrained" else None)
            times.append(time.perf_counter() - t)
            for con, flag in ((lenient, "ok"), (strict, "strict")):
                try:
                    con.validate(c.text)
                    if flag == "ok":
                        ok += 1
                    else:
                        ok_strict += 1
                except ConstraintViolation:
                    pass
            samples.append(c.text[:90])
        res[mode] = {
            "valid": ok,
            "valid_strict": ok_strict,
            "n": len(items),
            "mean_latency_s": statistics.mean(times),
            "samples": samples[:3],
        }
    return res


def prefix_reuse(llm: EmbeddedLLM, items, settings: GenerationSettings, max_actions: int) -> dict:
    """Decision latency along a rollout with and without KV reuse of the shared demo prefix.

    Two clients share the loaded model; their calls alternate step by step so that load from
    other processes hits both alike. Figures are medians over the later steps.
    """
    con = ActionListConstraint(max_actions=max_actions, upper=CODEC.upper)
    warm = EmbeddedLLM(device="cpu", prefix_cache=True)
    cold = EmbeddedLLM(device="cpu", prefix_cache=False)
    lat: dict[str, list[float]] = {"reuse": [], "no_reuse": []}
    cached: list[int] = []
    for system, user in items:
        for name, client in (("no_reuse", cold), ("reuse", warm)):
            c = client.complete(system_user(system, user), settings, con)
            lat[name].append(c.latency_s)
            if name == "reuse":
                cached.append(c.cached_prefix_tokens)
    out = {name: {"first_s": v[0], "later_median_s": statistics.median(v[1:]) if len(v) > 1 else None}
           for name, v in lat.items()}  # fmt: skip
    out["reuse"]["cached_tokens_later"] = cached[1:]
    out["prompt_tokens"] = llm.count_tokens(items[0][0] + items[0][1])
    return out


PLANNER_TASKS = [
    ("put the red block on the plate", {"red_block": (0.2, -0.1, 0.78), "plate": (0.4, 0.1, 0.76)}),
    ("open the drawer", {"drawer_handle": (0.3, 0.2, 0.9), "drawer": (0.3, 0.25, 0.85)}),
    (
        "stack the green cube on the blue cube",
        {"green_cube": (0.1, 0.0, 0.78), "blue_cube": (0.3, 0.1, 0.78)},
    ),
    ("press the button", {"button": (0.25, -0.2, 0.77)}),
    ("put the apple in the bowl", {"apple": (0.15, 0.2, 0.79), "bowl": (0.35, -0.1, 0.77)}),
]


def planner_validity(llm: EmbeddedLLM) -> dict:
    """Valid plans (grammar + scene objects) from the planning agent, with and without the grammar."""
    from dr_core.retrieve.planner import PlanningAgent, PlanningError, SceneState

    out = {}
    for constrained in (False, True):
        agent = PlanningAgent(llm, codec=CODEC, constrained=constrained, max_attempts=1)
        ok, samples = 0, []
        for instruction, objects in PLANNER_TASKS:
            scene = SceneState(objects=objects, gripper_open=True, gripper_position=(0.2, 0.0, 1.1))
            try:
                plan = agent.plan(instruction, scene)
                ok += 1
                samples.append(plan.text)
            except PlanningError as e:
                samples.append(f"invalid: {str(e)[:80]}")
        out["constrained" if constrained else "unconstrained"] = {
            "valid": ok,
            "n": len(PLANNER_TASKS),
            "samples": samples,
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=10, help="prompts per validity mode")
    ap.add_argument("--steps", type=int, default=5, help="decisions in the prefix-reuse rollout")
    ap.add_argument("--demos", type=int, default=4, help="demonstrations in each prompt")
    ap.add_argument("--max-actions", type=int, default=4)
    ap.add_argument("--max-new-tokens", type=int, default=128)
    ap.add_argument("--json", type=Path, help="also write the figures here")
    ap.add_argument("--only", default="validity,reuse,planner", help="sections: validity, reuse, planner")
    args = ap.parse_args()
    only = set(args.only.split(","))

    t = time.perf_counter()
    llm = EmbeddedLLM(device="cpu")
    llm.load()
    load_s = time.perf_counter() - t
    print(f"embedded model: {llm.model} (load {load_s:.1f} s)")
    figures: dict = {"load_s": load_s}
    if "validity" in only:
        llm.prefix_cache = False  # validity runs measure the model alone
        greedy = GenerationSettings(max_new_tokens=args.max_new_tokens, temperature=0.0)
        valid = figures["validity"] = validity(llm, prompts(args.n, args.demos), greedy, args.max_actions)
        print(f"valid action-list replies over {args.n} prompts ({args.demos} demos each, greedy):")
        for mode, r in valid.items():
            print(
                f"  {mode:13s} valid {r['valid']}/{r['n']} (strict: list only {r['valid_strict']}/{r['n']}), "
                f"mean latency {r['mean_latency_s']:.2f} s"
            )
            for sample in r["samples"]:
                print(f"      e.g. {sample!r}")
    if "reuse" in only:
        rollout = prompts(args.steps, 12, seed=7)  # a longer, shared demo part, as in a rollout
        reuse = prefix_reuse(llm, rollout, GenerationSettings(max_new_tokens=32, temperature=0.0), 1)
        figures["prefix_reuse"] = reuse
        print(
            f"prefix reuse over a {args.steps}-step rollout (12 shared demos, "
            f"{reuse['prompt_tokens']} prompt tokens, 1 constrained action per step, calls interleaved):"
        )
        for mode in ("no_reuse", "reuse"):
            r = reuse[mode]
            later = f"{r['later_median_s']:.2f} s" if r["later_median_s"] is not None else "-"
            extra = f", cached tokens later: {r['cached_tokens_later']}" if mode == "reuse" else ""
            print(f"  {mode:9s} first {r['first_s']:.2f} s, later median {later}{extra}")
    if "planner" in only:
        llm.prefix_cache = False
        plans = figures["planner"] = planner_validity(llm)
        print(
            f"planning agent, {len(PLANNER_TASKS)} instructions (valid = grammar + scene objects, 1 attempt):"
        )
        for mode, r in plans.items():
            print(f"  {mode:13s} valid {r['valid']}/{r['n']}: {r['samples']}")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
