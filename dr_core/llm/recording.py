"""Record and replay of LLM replies, keyed by a hash of model + messages + settings + grammar.

A recorded trace reproduces offline, and tests run real pipelines deterministically. The store
is a JSON-lines file, one request per line (append-only, so a crash loses at most one line and
files diff well). Failed constrained requests are recorded too, and replay raises the same
:class:`ConstraintFailedError`.

Modes: ``"replay"`` only reads (a miss raises :class:`ReplayMissError`); ``"record"`` always
calls the model and appends; ``"auto"`` replays what it has and records the rest.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from dr_core.llm.base import (
    ChatMessage,
    ClientWrapper,
    Completion,
    GenerationSettings,
    LLMClient,
)
from dr_core.llm.constraints import OutputConstraint
from dr_core.llm.exceptions import (
    ConstraintFailedError,
    ConstraintViolation,
    LLMConfigError,
    ReplayMissError,
)

RECORD_MODES = ("auto", "record", "replay")


class ReplyStore:
    """A JSON-lines file of recorded replies, loaded into a dict by key."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._lock = threading.Lock()
        self._records: dict[str, dict[str, Any]] = {}
        if self.path.exists():
            for n, line in enumerate(self.path.read_text(encoding="utf-8").splitlines(), 1):
                if not line.strip():
                    continue
                try:
                    rec = json.loads(line)
                    self._records[rec["key"]] = rec
                except (json.JSONDecodeError, KeyError, TypeError):
                    raise LLMConfigError(
                        f"{self.path}:{n} is not a recorded reply (JSON with a 'key')"
                    ) from None

    def __len__(self) -> int:
        return len(self._records)

    def __contains__(self, key: str) -> bool:
        return key in self._records

    def get(self, key: str) -> dict[str, Any] | None:
        return self._records.get(key)

    def put(self, key: str, record: dict[str, Any]) -> None:
        """Store and append one record (the last record of a key wins on load)."""
        rec = {"key": key, **record}
        with self._lock:
            self._records[key] = rec
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with self.path.open("a", encoding="utf-8") as f:
                f.write(json.dumps(rec, ensure_ascii=False, sort_keys=True) + "\n")


class RecordingClient(ClientWrapper):
    """Wraps any :class:`LLMClient`; records or replays its replies (same interface)."""

    def __init__(self, inner: LLMClient, store: ReplyStore | str | Path, *, mode: str = "auto"):
        if mode not in RECORD_MODES:
            raise LLMConfigError(f"record mode must be one of {', '.join(RECORD_MODES)}, got {mode!r}")
        super().__init__(inner)
        self.store = store if isinstance(store, ReplyStore) else ReplyStore(store)
        self.mode = mode

    def complete(
        self,
        messages: Sequence[ChatMessage],
        settings: GenerationSettings | None = None,
        constraint: OutputConstraint | None = None,
    ) -> Completion:
        """Replay the recorded reply of this exact request, or call the model (and record)."""
        settings = settings or GenerationSettings()
        key = self.key(messages, settings, constraint)
        if self.mode != "record":
            rec = self.store.get(key)
            if rec is not None:
                return self._replay(rec, constraint)
            if self.mode == "replay":
                raise ReplayMissError(
                    f"no recorded reply for request {key[:12]} ({self.inner.name}, {self.inner.model}) in "
                    f"{self.store.path}; run once with record mode 'auto' or 'record' to record it"
                )
        request = {"messages": [m.to_dict() for m in messages], "settings": settings.to_dict()}
        meta = {"backend": self.inner.name, "model": self.inner.model, "recorded_at": time.time()}
        try:
            c = self.inner.complete(messages, settings, constraint)
        except ConstraintFailedError as e:
            self.store.put(
                key, {**meta, "request": request, "failed": {"message": str(e), "attempts": e.attempts}}
            )
            raise
        self.store.put(key, {**meta, "request": request, "completion": c.to_dict()})
        return c

    def _replay(self, rec: dict[str, Any], constraint: OutputConstraint | None) -> Completion:
        if "failed" in rec:
            f = rec["failed"]
            raise ConstraintFailedError(
                f["message"], attempts=[tuple(a) for a in f["attempts"]], completions=[]
            )
        c = replace(Completion.from_dict(rec["completion"]), replayed=True)
        if constraint is None:
            return c
        try:
            return replace(c, value=constraint.validate(c.text))
        except ConstraintViolation as e:
            raise ConstraintFailedError(
                f"the recorded reply {c.text[:80]!r} no longer satisfies {constraint.name}: {e}",
                attempts=[(c.text, str(e))],
                completions=[c],
            ) from None
