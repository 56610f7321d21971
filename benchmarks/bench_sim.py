"""Simulator figures: expert success per task over N seeds, real-time factor without
rendering, and milliseconds per rendered frame.

    python benchmarks/bench_sim.py               # 50 seeds per task
    python benchmarks/bench_sim.py --seeds 10 --tasks seen
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dr_core.envs import make_env, task_info, task_names
from dr_core.envs.mujoco.render import render_available


def expert_success(name: str, seeds: int) -> tuple[int, float, float, float, list[str]]:
    """(successes, sim seconds, wall seconds, CPU seconds, failure notes) of the expert over
    ``seeds`` seeds. CPU seconds do not grow when other processes share the machine."""
    env = make_env(name, render=False)
    ok, sim_s, wall_s, notes = 0, 0.0, 0.0, []
    cpu_s = 0.0
    for seed in range(seeds):
        env.reset(seed=seed)
        t0, c0 = time.perf_counter(), time.process_time()
        for wp in env.expert_waypoints():
            env.step(wp.as_action())
            sim_s += env.last_step_info.sim_time_s
            if not env.last_step_info.ok:
                notes.append(f"seed {seed}: {env.last_step_info.message}")
                break
        wall_s += time.perf_counter() - t0
        cpu_s += time.process_time() - c0
        if env.success():
            ok += 1
        elif env.last_step_info.ok:
            notes.append(f"seed {seed}: all steps ran, task not solved")
    return ok, sim_s, wall_s, cpu_s, notes


def ms_per_frame(frames: int = 100, size: tuple[int, int] = (128, 128)) -> dict[str, float]:
    """Milliseconds per rendered frame for one camera: RGB only, and RGB + depth + segmentation."""
    env = make_env("put_item_in_drawer", cameras=("front",), image_size=size)
    env.reset(seed=0)
    out = {}
    for label, kw in (("rgb", {"depth": False, "segmentation": False}), ("rgb+depth+seg", {})):
        env.renderer.render(env.sim.data, **kw)  # warm up
        t = time.perf_counter()
        for _ in range(frames):
            env.renderer.render(env.sim.data, **kw)
        out[label] = 1000 * (time.perf_counter() - t) / frames
    env.close()
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=50)
    p.add_argument("--tasks", default="all", help="split or comma-separated names")
    args = p.parse_args()
    names = (
        task_names(args.tasks)
        if "," not in args.tasks and args.tasks in ("all", "seen", "unseen", "unseen_l1", "unseen_l2")
        else args.tasks.split(",")
    )
    print(f"expert success over {args.seeds} seeds (seeds 0..{args.seeds - 1}, random variation per seed)")
    print(f"{'task':32s} {'split':10s} {'success':>9s} {'RTF':>7s} {'RTF-cpu':>8s}")
    total_sim = total_wall = total_cpu = 0.0
    rates = []
    for name in names:
        info = task_info(name)
        ok, sim_s, wall_s, cpu_s, notes = expert_success(name, args.seeds)
        total_sim += sim_s
        total_wall += wall_s
        total_cpu += cpu_s
        rates.append(ok / args.seeds)
        split = info.split if info.level is None else f"L{info.level}"
        print(
            f"{name:32s} {split:10s} {ok:4d}/{args.seeds:<4d} {sim_s / wall_s:7.1f} {sim_s / cpu_s:8.1f}",
            flush=True,
        )
        for n in notes[:3]:
            print(f"    {n}")
    print(f"mean expert success {100 * np.mean(rates):.1f}%, min {100 * min(rates):.0f}%")
    splits = {s: len([n for n in names if n in task_names(s)]) for s in ("seen", "unseen_l1", "unseen_l2")}
    print(
        f"tasks: {len(names)} (seen {splits['seen']}, Level-1 {splits['unseen_l1']}, Level-2 "
        f"{splits['unseen_l2']}); experts at >= 95%: {sum(r >= 0.95 for r in rates)} of {len(names)}"
    )
    print(f"real-time factor without rendering (sim s / wall s, IK included): {total_sim / total_wall:.1f}")
    print(f"... per CPU second of this process (independent of other load): {total_sim / total_cpu:.1f}")
    ok, why = render_available()
    if ok:
        for label, ms in ms_per_frame().items():
            print(f"ms per rendered 128x128 frame ({label}, one camera, MUJOCO_GL={why}): {ms:.1f}")
        for label, ms in ms_per_frame(size=(256, 256)).items():
            print(f"ms per rendered 256x256 display frame ({label}, one camera): {ms:.1f}")
    else:
        print(f"rendering unavailable: {why}")


if __name__ == "__main__":
    main()
