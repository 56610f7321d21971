"""Run a grid's episodes: in this process, across local processes, or on a Ray cluster.

Work is split into units (method, task, episode, seed). Units of one scene (task, episode) go
to a worker together: their prompts share long prefixes (the same demos under every sampling
seed; the dynamic demos of ``ddl`` and ``cdl``), which a local LLM backend then evaluates once.
Every worker builds its own :class:`~dr_core.workspace.Workspace` from the run's config and
replays the stored test states; only the main process writes the run database, one commit per
finished episode.
"""

from __future__ import annotations

import itertools
import json
import multiprocessing
import os
import socket
import time
import traceback
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dr_core.evaluation.exceptions import EvalError
from dr_core.evaluation.grids import make_grid
from dr_core.evaluation.protocol import EvalConfig, TestEpisode, load_or_draw_test_episodes
from dr_core.evaluation.store import HARNESS_ERROR, EpisodeRow, RunStore, record_path
from dr_core.llm.recording import RECORD_MODES
from dr_core.methods import build
from dr_core.run_config import RunConfig

RAY_INSTALL = "pip install 'ray[default]'"


@dataclass(frozen=True, kw_only=True)
class WorkUnit:
    method: str
    task: str
    episode: int
    seed: int

    @property
    def key(self) -> tuple[str, str, int, int]:
        return (self.method, self.task, self.episode, self.seed)


@dataclass(frozen=True, kw_only=True)
class RunOutcome:
    """What one call of :func:`run_evaluation` did."""

    run_dir: Path
    total: int  # units of the whole run
    skipped: int  # already stored (resume)
    done: int  # finished in this call
    successes: int  # of those
    harness_errors: int
    remaining: int  # left for a later --resume (limit reached or interrupted)
    wall_s: float
    ray_nodes: tuple[str, ...] = ()  # ids of the Ray nodes that ran this call's episodes


def work_units(config: EvalConfig, methods: list[RunConfig]) -> list[WorkUnit]:
    """Every unit of a run, scene by scene (so a partial run compares all methods on the same
    scenes), and within a scene method by method, its seeds in a row (shared prompt prefixes)."""
    return [
        WorkUnit(method=m.name, task=t, episode=e, seed=s)
        for t in config.tasks
        for e in range(config.episodes)
        for m in methods
        for s in range(config.seeds)
    ]


def scene_groups(units: list[WorkUnit]) -> list[list[WorkUnit]]:
    """``units`` cut into runs of one scene (task, episode), order kept."""
    return [list(g) for _, g in itertools.groupby(units, key=lambda u: (u.task, u.episode))]


def threads_per_worker(workers: int) -> int:
    """Split this machine's cores between worker processes (each LLM uses its share)."""
    from dr_core.llm.llama_cpp_local import available_cores

    return max(1, available_cores() // workers)


class EpisodeWorker:
    """Runs units for one run: one workspace, the stored scenes, an env per task."""

    def __init__(self, config: EvalConfig, run_dir: str | Path, record_mode: str = "auto", llm: Any = None):
        from dr_core.workspace import Workspace

        self.config = config
        self.run_dir = Path(run_dir)
        self.record_mode = record_mode
        self.methods = {m.name: m for m in make_grid(config)}
        self.episodes: dict[str, list[TestEpisode]] = load_or_draw_test_episodes(run_dir, config)
        self.workspace = Workspace(config.run.library, config.run)
        self._llm = llm  # an injected client (tests, custom backends): in-process runs only
        self._memos: dict[str, Any] = {}  # one greedy-reply memo per LLM of the grid
        self._envs: dict[tuple[str, bool], Any] = {}

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self.workspace.close()

    def _env(self, task: str, render: bool) -> Any:
        if self.config.run.env == "rlbench":
            render = True  # RLBench renders its cameras always: one env per task
        key = (task, render)
        if key not in self._envs:
            if self.config.run.env == "rlbench":
                self._envs[key] = self.workspace.make_env(task, "rlbench")
            else:
                from dr_core.recompose.predictors.base import QUERY_CAMERA

                # A decision reads one image, the encoder's: the other cameras, depth and
                # segmentation would be rendered for nothing.
                self._envs[key] = self.workspace.make_env(
                    task, render=render, cameras=(QUERY_CAMERA,), images=("rgb",)
                )
        return self._envs[key]

    def _memo(self, llm: Any, build: Any) -> Any:
        """The worker's one memo of greedy replies for the LLM settings ``llm`` (built once)."""
        key = json.dumps(dict(llm), sort_keys=True, default=str)
        if key not in self._memos:
            from dr_core.llm.memo import MemoClient

            self._memos[key] = MemoClient(build())
        return self._memos[key]

    def _view(self, m: RunConfig, unit: WorkUnit) -> Any:
        from dr_core.llm.recording import RecordingClient

        # Native runtimes answer from a worker process: a llama.cpp crash fails one episode
        # (its row records the error and --resume retries it), not the whole run.
        view = self.workspace.derive(m.override(llm={"isolation": "auto", **m.llm}))
        run = view.run
        if m.uses_llm_for_actions or m.planner == "llm":
            # The model is built once per worker, behind one memo of greedy replies (the same
            # prompt under another seed is answered once); each episode gets its own reply file.
            inner = self._memo(m.llm, lambda: self._llm if self._llm is not None else view.llm())
            path = record_path(self.run_dir, m.name, unit.task, unit.episode, unit.seed)
            planner_spec, own_spec = view.planner_spec(), dict(run.llm)
            llm = {**m.llm, "record_path": str(path), "record_mode": self.record_mode}
            view = view.derive(run.override(llm=llm))
            view.use_llm(RecordingClient(inner, path, mode=self.record_mode))
            if m.planner == "llm" and planner_spec != own_spec and self._llm is None:
                # The planner's own model (the untuned embedded one): its own memo and replies.
                # Keyed as a method's own model is (m.llm, without the isolation), so a row
                # that acts with the untuned model shares these replies.
                planner = self._memo(
                    {**m.llm, "model": planner_spec["model"]},
                    lambda: view.derive(run.override(llm=planner_spec)).llm(),
                )
                ppath = path.with_name(f"{path.stem}.planner{path.suffix}")
                view.use_planner_llm(RecordingClient(planner, ppath, mode=self.record_mode))
        return view

    def run(self, unit: WorkUnit) -> EpisodeRow:
        """One episode; a failure inside the harness becomes a row the next resume retries."""
        from dr_core.rollout import run_episode

        ep = self.episodes[unit.task][unit.episode]
        t0 = time.perf_counter()

        def row(**outcome: Any) -> EpisodeRow:
            return EpisodeRow(
                method=unit.method,
                task=unit.task,
                episode=unit.episode,
                seed=unit.seed,
                env_seed=ep.env_seed,
                variation=ep.variation,
                **outcome,
            )

        try:
            m = self.methods[unit.method]
            view = self._view(m, unit)
            planner, predictor = build(
                m, view, task=unit.task, episode_seed=ep.env_seed, variation=ep.variation, eval_seed=unit.seed
            )
            env = self._env(unit.task, render=m.encoder != "none")
            result = run_episode(
                env,
                predictor,
                seed=ep.env_seed,
                variation=ep.variation,
                state=self._scene(env, ep, unit.seed),
                max_steps=self.config.max_steps,
                requery_every=self.config.requery_every,
            )
            trace = result.to_dict()
            trace["metrics"] = self._metrics(view, ep, trace)
        except Exception as e:  # noqa: BLE001 - kept as a row, so one bad episode never ends a run
            return row(
                success=False,
                outcome=HARNESS_ERROR,
                reason=f"{type(e).__name__}: {e}",
                steps=0,
                wall_s=time.perf_counter() - t0,
                trace={"traceback": traceback.format_exc()},
            )
        return row(
            success=result.success,
            outcome=result.outcome,
            reason=result.reason,
            steps=len(result.steps),
            wall_s=result.wall_s,
            trace=trace,
        )

    def _scene(self, env: Any, ep: TestEpisode, seed: int) -> dict[str, Any] | None:
        """The stored scene, jittered by a few mm for this seed (MuJoCo); on RLBench a stored
        test episode folder, or None to reset from the episode's seed and variation."""
        if self.config.run.env == "rlbench":
            return dict(ep.state) if ep.state else None
        if self.config.pose_jitter_mm <= 0:
            return dict(ep.state)
        import numpy as np

        from dr_core.evaluation.protocol import jitter_scene

        rng = np.random.default_rng([ep.env_seed, int(seed)])
        return jitter_scene(env, ep.state, rng, self.config.pose_jitter_mm)

    def _metrics(self, view: Any, ep: TestEpisode, trace: dict[str, Any]) -> dict[str, Any]:
        """What the report aggregates without reading whole traces: plan quality against the
        expert plan, demos really in the prompt, the codec, a digest of the actions."""
        import hashlib

        from dr_core.evaluation.quality import plan_metrics

        decisions = [d.get("trace", d) for d in trace.get("decisions", [])]
        # The first decision with a plan (else the first at all: bs's says "none")
        first = next((d for d in decisions if d.get("plan")), decisions[0] if decisions else None)
        out: dict[str, Any] = {
            "plan_source": first.get("plan_source", "") if first else "",
            "demos_in_prompt": [
                d.get("demos_in_prompt") for d in decisions if d.get("demos_in_prompt") is not None
            ],
            "rotation_rounding": view.codec.rotation_rounding,
            "actions_digest": hashlib.sha256(
                json.dumps([d.get("actions", []) for d in decisions]).encode()
            ).hexdigest()[:16],
        }
        if self.config.run.env == "mujoco":
            try:
                expert = [str(x) for x in view.expert_plan(ep.task, ep.env_seed, ep.variation)]
            except Exception:  # noqa: BLE001 - no expert plan: no plan quality for this row
                expert = None
            # bs makes no plan, so it has no plan quality; an episode without a decision counts
            # as an empty plan.
            if expert is not None and not (first and first.get("plan_source") == "none"):
                plan = list(first["plan"]) if first else []
                out["plan_quality"] = {**plan_metrics(plan, expert), "plan": plan, "expert": expert}
        return out


# -- worker processes --------------------------------------------------------------------------
_WORKER: EpisodeWorker | None = None


def _init_worker(config: dict[str, Any], run_dir: str, record_mode: str, threads: int) -> None:
    global _WORKER
    from dr_core.llm.llama_cpp_local import THREADS_ENV

    # Without this, every worker's llama.cpp / torch would use all cores and they would contend.
    os.environ.setdefault(THREADS_ENV, str(threads))
    try:
        import torch

        torch.set_num_threads(threads)
    except ImportError:
        pass
    _WORKER = EpisodeWorker(EvalConfig.from_dict(config), run_dir, record_mode)


def _run_group(units: list[WorkUnit]) -> list[dict[str, Any]]:
    assert _WORKER is not None, "worker not initialised"
    return [_WORKER.run(u).to_dict() for u in units]


def _in_process(worker: EpisodeWorker, units: list[WorkUnit]) -> Iterator[EpisodeRow]:
    for u in units:
        yield worker.run(u)


def _in_pool(config: EvalConfig, run_dir: Path, record_mode: str, units: list[WorkUnit], workers: int):
    # spawn: a fresh interpreter per worker (fork would copy MuJoCo/torch state and threads).
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(config.to_dict(), str(run_dir), record_mode, threads_per_worker(workers)),
    )
    try:
        # One scene per task, and one queued behind each worker, so an interruption abandons
        # little work.
        pending: set[Any] = set()
        it = iter(scene_groups(units))
        for g in it:
            pending.add(pool.submit(_run_group, g))
            if len(pending) >= 2 * workers:
                break
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                try:
                    rows = f.result()
                except BrokenProcessPool:
                    raise EvalError(
                        "a worker process died (out of memory, or it could not build its workspace); "
                        "finished episodes are stored: run with --workers 1 to see the error, then "
                        "--resume"
                    ) from None
                for row in rows:
                    yield EpisodeRow.from_dict(row)
                nxt = next(it, None)
                if nxt is not None:
                    pending.add(pool.submit(_run_group, nxt))
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


_RAY_WORKERS: dict[str, EpisodeWorker] = {}


def _ray_task(
    config: dict[str, Any], run_dir: str, record_mode: str, units: list[WorkUnit]
) -> tuple[str, list[dict[str, Any]]]:
    """One scene's units on a Ray worker process, reusing that process's EpisodeWorker;
    returns the id of the node that ran them, and their rows."""
    import ray

    cfg = EvalConfig.from_dict(config)
    key = cfg.config_hash() + run_dir
    if key not in _RAY_WORKERS:
        _RAY_WORKERS[key] = EpisodeWorker(cfg, run_dir, record_mode)
    rows = [_RAY_WORKERS[key].run(u).to_dict() for u in units]
    return ray.get_runtime_context().get_node_id(), rows


def _check_ray_address(address: str) -> None:
    """Fail at once on a HOST:PORT nobody listens at (ray.init would retry for minutes)."""
    host, sep, port = address.rpartition(":")
    if "://" in address or address == "auto":
        return  # ray://HOST:PORT (Ray Client) and "auto" are Ray's own to resolve
    if not sep or not port.isdigit():
        raise EvalError(
            "--ray-address must be 'local', 'auto', HOST:PORT of a cluster's head (e.g. 10.0.0.5:6379) "
            f"or ray://HOST:PORT, got {address!r}"
        )
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=5).close()  # [::1]:6379 too
    except OSError as e:
        raise EvalError(
            f"no Ray cluster answers at {address} ({e.strerror or e}); start its head with "
            f"'ray start --head --port {port}', or pass 'local' for a Ray instance on this machine"
        ) from None


def _on_ray(
    config: EvalConfig,
    run_dir: Path,
    record_mode: str,
    units: list[WorkUnit],
    address: str,
    nodes: set[str],
) -> Iterator[EpisodeRow]:
    """Each scene group as one Ray task; ``nodes`` collects the ids of the nodes that ran one."""
    try:
        import ray
    except ImportError:
        raise EvalError(f"--ray-address needs Ray, which is not installed: {RAY_INSTALL}") from None
    if not ray.is_initialized():
        # "local" starts a Ray instance on this machine; anything else is a cluster address.
        ray.init(address=None if address == "local" else address, include_dashboard=False)
    remote = ray.remote(_ray_task)
    args = (config.to_dict(), str(run_dir.resolve()), record_mode)
    refs = [remote.remote(*args, g) for g in scene_groups(units)]
    try:
        while refs:
            done, refs = ray.wait(refs, num_returns=1)
            node, rows = ray.get(done[0])
            nodes.add(node)
            for row in rows:
                yield EpisodeRow.from_dict(row)
    finally:
        for r in refs:
            ray.cancel(r)


def run_evaluation(
    config: EvalConfig,
    run_dir: str | Path,
    *,
    workers: int = 1,
    resume: bool = False,
    record_mode: str = "auto",
    ray_address: str | None = None,
    llm: Any = None,
    limit: int | None = None,
    progress: bool = True,
    on_row: Callable[[EpisodeRow], None] | None = None,
) -> RunOutcome:
    """Run (or with ``resume`` continue) ``config`` in ``run_dir``; return what was done.

    ``llm`` injects an LLM client (in-process runs only: ``workers=1``, no Ray); ``limit`` stops
    after that many episodes, leaving the rest for a resume.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise EvalError(f"workers must be an integer >= 1, got {workers!r}")
    if record_mode not in RECORD_MODES:
        raise EvalError(f"record mode must be one of {', '.join(RECORD_MODES)}, got {record_mode!r}")
    if llm is not None and (workers > 1 or ray_address):
        raise EvalError("an injected LLM client runs in this process only: use workers=1 and no Ray")
    if limit is not None and limit < 0:
        raise EvalError(f"limit must be >= 0, got {limit}")
    if ray_address and ray_address != "local":
        _check_ray_address(ray_address)  # before the run dir exists
    run_dir = Path(run_dir)
    t0 = time.perf_counter()
    methods = make_grid(config)
    from dr_core.data.store import LibraryStore

    LibraryStore.open(config.run.library).close()  # a missing library fails before the run dir exists
    store = RunStore.create(run_dir, config, [m.to_dict() for m in methods], resume=resume)
    try:
        load_or_draw_test_episodes(run_dir, config)  # drawn once, here, before any worker starts
        units = work_units(config, methods)
        finished = store.finished()
        todo = [u for u in units if u.key not in finished]
        todo_now = todo if limit is None else todo[:limit]
        done = successes = errors = 0
        bar = _progress(len(units), len(units) - len(todo), enabled=progress)
        worker = None
        ray_nodes: set[str] = set()
        try:
            if todo_now and (ray_address or workers > 1):
                encode_library_once(config, methods)
            if not todo_now:
                rows: Iterator[EpisodeRow] = iter(())
            elif ray_address:
                rows = _on_ray(config, run_dir, record_mode, todo_now, ray_address, ray_nodes)
            elif workers > 1:
                rows = _in_pool(config, run_dir, record_mode, todo_now, min(workers, len(todo_now)))
            else:
                worker = EpisodeWorker(config, run_dir, record_mode, llm)
                rows = _in_process(worker, todo_now)
            for row in rows:
                store.add(row)
                done += 1
                successes += row.success
                errors += row.outcome == HARNESS_ERROR
                if on_row is not None:
                    on_row(row)
                bar.update(1)
                bar.set_postfix_str(f"success {successes}/{done} = {successes / done:.0%}", refresh=False)
        finally:
            bar.close()
            if worker is not None:
                worker.close()
        return RunOutcome(
            run_dir=run_dir,
            total=len(units),
            skipped=len(units) - len(todo),
            done=done,
            successes=successes,
            harness_errors=errors,
            remaining=len(todo) - done,
            wall_s=time.perf_counter() - t0,
            ray_nodes=tuple(sorted(ray_nodes)),
        )
    finally:
        store.close()


def encode_library_once(config: EvalConfig, methods: list[RunConfig]) -> None:
    """Compute the library's features for each encoder of the grid into its feature cache, so
    that the workers (or Ray nodes, sharing the library's folder) load them instead of each
    encoding the whole library at once."""
    from dr_core.workspace import Workspace

    for encoder in sorted({m.encoder for m in methods} - {"none"}):
        ws = Workspace(config.run.library, config.run.override(encoder=encoder, planner="expert"))
        try:
            ws.features()
        finally:
            ws.close()


def _progress(total: int, initial: int, *, enabled: bool) -> Any:
    from tqdm import tqdm

    # The bar's rate and ETA count only this call's episodes (initial = resumed ones).
    return tqdm(
        total=total, initial=initial, desc="dr eval", unit="ep", disable=not enabled, dynamic_ncols=True
    )
