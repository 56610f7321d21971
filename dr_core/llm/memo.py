"""Answer a repeated deterministic request from memory.

Greedy decoding (temperature 0) gives one reply per request whatever the sampling seed, so an
evaluation that asks the same prompt under three seeds (the same scene, the same demos) needs
the model once. Sampled requests (temperature > 0) always go to the model.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from dr_core.llm.base import (
    ChatMessage,
    ClientWrapper,
    Completion,
    GenerationSettings,
)
from dr_core.llm.constraints import OutputConstraint
from dr_core.llm.exceptions import ConstraintFailedError


class MemoClient(ClientWrapper):
    """Wraps an LLM client; greedy requests seen before are answered with the earlier reply
    (``replayed=True``, no latency), failures included. At most ``capacity`` replies are kept."""

    def __init__(self, inner: Any, capacity: int = 4096):
        super().__init__(inner)
        self.capacity = capacity
        self.hits = 0
        self._memo: OrderedDict[str, Completion | ConstraintFailedError] = OrderedDict()

    def complete(
        self,
        messages: Sequence[ChatMessage],
        settings: GenerationSettings | None = None,
        constraint: OutputConstraint | None = None,
    ) -> Completion:
        settings = settings or GenerationSettings()
        if settings.temperature > 0:
            return self.inner.complete(messages, settings, constraint)
        key = self.key(messages, replace(settings, seed=None), constraint)  # greedy: the seed changes nothing
        if key in self._memo:
            self._memo.move_to_end(key)
            self.hits += 1
            hit = self._memo[key]
            if isinstance(hit, ConstraintFailedError):
                raise hit
            return replace(hit, replayed=True, latency_s=0.0, prefill_s=0.0)
        try:
            c = self.inner.complete(messages, settings, constraint)
        except ConstraintFailedError as e:
            self._remember(key, e)
            raise
        self._remember(key, c)
        return c

    def _remember(self, key: str, value: Completion | ConstraintFailedError) -> None:
        self._memo[key] = value
        while len(self._memo) > self.capacity:
            self._memo.popitem(last=False)
