"""The caches around one library: its store, demos, image features, encoders, LLMs and
skill libraries, built lazily and shared.

The CLI's ``dr rollout``, the dashboard and the evaluation harness all load the same things:
:class:`Workspace` builds each on first use, keyed by the settings it was built for, and
rebuilds what depends on labels when they change (:meth:`Workspace.invalidate`). A view
(:meth:`Workspace.derive`) holds one run's settings, a :class:`dr_core.run_config.RunConfig`;
which planner and predictor to build from them is :func:`dr_core.methods.build`'s business.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import numpy as np

from dr_core.config import DRConfig
from dr_core.data.records import Demo
from dr_core.decompose.skills import SkillLabel
from dr_core.recompose.predictors import SkillLibrary
from dr_core.run_config import RunConfig


class Workspace:
    """A library directory plus lazily built backends; safe to share between threads."""

    def __init__(self, library: str | Path, run: RunConfig | None = None):
        from dr_core.data.store import LibraryStore

        self.store = LibraryStore.open(library)
        self.root = Path(self.store.root)
        self.run = run or RunConfig()
        # The library's own grid (its actions were encoded with it), binned with the configured
        # rotation rounding: predictors re-encode stored poses, so either rounding serves.
        self.codec = self.store.metadata.codec().with_rounding(self.run.codec.rotation_rounding)
        # Shared by every view of this workspace (see derive): the loaded models and caches.
        self._lock = threading.RLock()
        self._shared: dict[str, Any] = {
            "demos": None,
            "features": {},
            "encoders": {},
            "llms": {},
            "expert": {},
            "generation": 0,
        }

    def derive(self, run: RunConfig | None = None) -> Workspace:
        """A view with another run's settings (one browser session's, one method's) sharing the
        store, the demos and every loaded model with this one."""
        view = object.__new__(Workspace)
        view.__dict__.update(self.__dict__)
        view.run = run or self.run
        view.codec = self.codec.with_rounding(view.run.codec.rotation_rounding)
        return view

    @property
    def config(self) -> DRConfig:
        """This view's hyperparameters (retrieval and codec), as a ``--config`` file holds them."""
        return self.run.dr_config

    @property
    def generation(self) -> int:
        """Bumped by every invalidate(); callers cache against it."""
        return int(self._shared["generation"])

    def close(self) -> None:
        self.store.close()

    # -- the library -------------------------------------------------------------------------
    def demos(self) -> list[Demo]:
        with self._lock:
            if self._shared["demos"] is None:
                self._shared["demos"] = list(self.store.demos())
            return self._shared["demos"]

    def invalidate(self) -> None:
        """Labels changed: drop the cached demos (and with them tokens, IDF weights and plan
        similarities, which predictors rebuild from the demos)."""
        with self._lock:
            self._shared["demos"] = None
            self._shared["generation"] += 1

    def movable_objects(self, task: str | None) -> tuple[str, ...]:
        """The graspable objects of ``task`` from the env's task registry (any task, seen or
        unseen), or none where the registry does not know it (an RLBench task: the planner then
        works from the observation's objects alone). Never the library's metadata, which knows
        only the seen tasks."""
        rule = self.grasp_rule(task)
        return rule.graspable if rule is not None else ()

    def grasp_rule(self, task: str | None) -> Any:
        """The registry's scene of ``task`` and what can be grasped in it (a
        :class:`~dr_core.retrieve.planner.agent.GraspRule`), or None where the registry does not know
        the task."""
        from dr_core.envs import task_info
        from dr_core.envs.exceptions import UnknownTaskError
        from dr_core.retrieve.planner.agent import GraspRule

        try:
            info = task_info(task) if task else None
        except UnknownTaskError:
            return None
        return None if info is None else GraspRule(tuple(info.objects), tuple(info.movable_objects))

    # -- perception --------------------------------------------------------------------------
    def encoder(self) -> Any:
        name = self.run.encoder
        if name == "none":
            return None
        with self._lock:
            if name not in self._shared["encoders"]:
                from dr_core.perception import make_encoder

                self._shared["encoders"][name] = make_encoder(name)
            return self._shared["encoders"][name]

    def features(self) -> np.ndarray | None:
        """phi_vis of every demo's first front image, cached in the library directory by
        image content, so only new or changed images are encoded."""
        with self._lock:
            key = (self.run.encoder, self.generation)
            cached = self._shared["features"]
            if key in cached:
                return cached[key]
            encoder = self.encoder()
            images = [d.keyframes[0].images.get("front") for d in self.demos()]
            feats = None
            if encoder is not None and all(im is not None for im in images):
                from dr_core.perception.cache import FeatureCache

                cache = FeatureCache.for_library(self._feature_root(), encoder)
                feats = cache.encode(encoder, images, prune=True)
                cache.save()
            cached[key] = feats
            return feats

    def _feature_root(self) -> Path:
        """Where features/ goes: the library itself, or a folder in the user cache when the
        library is read-only (e.g. installed with the package)."""
        import hashlib
        import os

        try:
            (self.root / "features").mkdir(exist_ok=True)
            if os.access(self.root / "features", os.W_OK):
                return self.root
        except OSError:
            pass
        from dr_core.data.paths import cache_library_path

        digest = hashlib.sha256(str(self.root.resolve()).encode()).hexdigest()[:16]
        return cache_library_path().parent / "feature-caches" / digest

    def skill_library(self) -> SkillLibrary:
        """The library as predictors use it, one per label generation and encoder, so its
        token index and IDF weights are built once and not on every predictor."""
        key = (self.generation, self.run.encoder, self.codec.rotation_rounding)
        with self._lock:
            libs = self._shared.setdefault("libraries", {})
            if key not in libs:
                for k in [k for k in libs if k[0] != self.generation]:
                    del libs[k]  # an older generation's tokens are stale
                libs[key] = SkillLibrary(
                    demos=self.demos(), codec=self.codec, features=self.features(), encoder=self.encoder()
                )
            return libs[key]

    # -- reasoning backends ------------------------------------------------------------------
    def llm(self) -> Any:
        key = json.dumps(dict(self.run.llm), sort_keys=True, default=str)
        with self._lock:
            if key not in self._shared["llms"]:
                from dr_core.llm import make_llm

                self._shared["llms"][key] = make_llm(dict(self.run.llm))
            return self._shared["llms"][key]

    def use_llm(self, client: Any) -> None:
        """Use an already built LLM client (any object with ``complete``) for this view's LLM
        settings, e.g. a recorded-reply client in tests or a custom backend. The planner then
        uses it too."""
        key = json.dumps(dict(self.run.llm), sort_keys=True, default=str)
        with self._lock:
            self._shared["llms"][key] = client
            self._shared.setdefault("given_llms", set()).add(key)

    def planner_spec(self) -> dict[str, Any]:
        """The planning agent's LLM settings: this view's, except that the embedded model plans
        untuned, since its adapters (``dr train-embedded``) are trained on action replies, not
        on plans."""
        from dr_core.llm.registry import canonical_backend

        spec = dict(self.run.llm)
        if canonical_backend(str(spec.get("backend", "embedded"))) == "embedded":
            spec["model"] = "untuned"
        return spec

    def use_planner_llm(self, client: Any) -> None:
        """Like :meth:`use_llm`, for the planning agent's LLM (:meth:`planner_spec`)."""
        key = json.dumps(self.planner_spec(), sort_keys=True, default=str)
        with self._lock:
            self._shared["llms"][key] = client
            self._shared.setdefault("given_planner_llms", set()).add(key)

    def planner_llm(self) -> Any:
        """The planning agent's LLM (:meth:`planner_spec`). A client given with :meth:`use_llm`
        serves the planner too, unless one was given with :meth:`use_planner_llm`."""
        spec = self.planner_spec()
        own = json.dumps(dict(self.run.llm), sort_keys=True, default=str)
        key = json.dumps(spec, sort_keys=True, default=str)
        given, given_planner = self._shared.get("given_llms", ()), self._shared.get("given_planner_llms", ())
        if key == own or (own in given and key not in given_planner):
            return self.llm()
        if key in given_planner:
            return self._shared["llms"][key]
        return self.derive(self.run.override(llm=spec)).llm()

    def expert_plan(
        self, task: str, seed: int | None = None, variation: int | None = None
    ) -> tuple[SkillLabel, ...]:
        """The skills of the scripted expert on this episode, labelled by the ground-truth
        annotator: the plan an ideal planner would predict."""
        key = (task, seed, variation)
        plans = self._shared["expert"]
        with self._lock:
            if key not in plans:
                from dr_core.decompose.annotation import annotate_demo
                from dr_core.decompose.annotation.ground_truth import GroundTruthAnnotator
                from dr_core.envs import make_env, task_info

                env = make_env(task, render=False)
                try:
                    if variation is None:
                        # The episode's own variation: the one reset(seed) draws, not variation 0.
                        env.reset(seed=seed or 0)
                        variation = int(env.get_state()["variation"])
                    # No camera images: the annotator reads only the keyframes' poses and states.
                    demo = env.get_demos(1, seed=seed or 0, variation=variation, cameras=())[0]
                finally:
                    env.close()
                labelled = annotate_demo(demo, GroundTruthAnnotator(), task_info(task).movable_objects).demo
                plans[key] = tuple(s for s in labelled.skills if s is not None)
            return plans[key]

    def plan_examples(self) -> Any:
        """The library's demos as planning examples (instruction, scene, cleaned labels), one
        index per label generation."""
        key = self.generation
        with self._lock:
            cache = self._shared.setdefault("plan_examples", {})
            if key not in cache:
                from dr_core.retrieve.planner import PlanExampleIndex

                cache.clear()
                cache[key] = PlanExampleIndex.from_demos(self.demos())
            return cache[key]

    def make_env(self, task: str, backend: str = "mujoco", **kwargs: Any) -> Any:
        from dr_core.envs import make_env

        return make_env(task, backend, **kwargs)
