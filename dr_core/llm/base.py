"""The LLM interface: chat messages in, one completion out.

Every backend (OpenAI-compatible endpoint, local transformers, the embedded SmolLM2) implements
:class:`LLMClient`. A predictor calls it with a system + user message pair
(:func:`system_user`); an :class:`~dr_core.llm.constraints.OutputConstraint` forces the reply
into a grammar (local backends while decoding, remote ones by guided decoding or
validate-and-retry) and parses it.
"""

from __future__ import annotations

import hashlib
import io
import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from dr_core.llm.exceptions import ConstraintFailedError, ConstraintViolation, LLMConfigError

if TYPE_CHECKING:
    from dr_core.llm.constraints import OutputConstraint
    from dr_core.llm.token_logprobs import TokenLogprobs

ROLES = ("system", "user", "assistant")

# An image attached to a message: H x W x 3 uint8 array, PNG/JPEG bytes, or a file path.
ImageInput = np.ndarray | bytes | Path


@dataclass(frozen=True, kw_only=True)
class ChatMessage:
    """One chat turn. ``images`` are only accepted by vision backends."""

    role: str
    content: str
    images: tuple[ImageInput, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise LLMConfigError(f"message role must be one of {', '.join(ROLES)}, got {self.role!r}")
        if not isinstance(self.content, str):
            raise LLMConfigError(f"message content must be a string, got {type(self.content).__name__}")
        object.__setattr__(self, "images", tuple(self.images))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form; images appear as content hashes (what a record key needs)."""
        d: dict[str, Any] = {"role": self.role, "content": self.content}
        if self.images:
            d["images"] = [image_digest(im) for im in self.images]
        return d


def system_user(system: str, user: str) -> list[ChatMessage]:
    """The message pair a predictor sends: the prompt builder's system text and user text."""
    return [ChatMessage(role="system", content=system), ChatMessage(role="user", content=user)]


@dataclass(frozen=True, kw_only=True)
class GenerationSettings:
    """Decoding settings. Defaults follow X-ICM / the paper: temperature 0.1, 256 new tokens.

    ``temperature == 0`` means greedy decoding. ``seed`` makes sampling reproducible on local
    backends and is passed on to servers that accept it.
    """

    max_new_tokens: int = 256
    temperature: float = 0.1
    top_p: float = 1.0
    seed: int | None = 0
    stop: tuple[str, ...] = ()
    top_logprobs: int = 0  # > 0: fill Completion.logprobs with this many alternatives per token

    def __post_init__(self) -> None:
        if self.max_new_tokens < 1:
            raise LLMConfigError(f"max_new_tokens must be >= 1, got {self.max_new_tokens}")
        if self.temperature < 0:
            raise LLMConfigError(f"temperature must be >= 0 (0 = greedy), got {self.temperature}")
        if not 0 < self.top_p <= 1:
            raise LLMConfigError(f"top_p must be in (0, 1], got {self.top_p}")
        if not 0 <= self.top_logprobs <= 20:
            raise LLMConfigError(f"top_logprobs must be in 0..20 (0 = off), got {self.top_logprobs}")
        object.__setattr__(self, "stop", tuple(self.stop))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["stop"] = list(self.stop)
        if not self.top_logprobs:  # left out when off: record keys made before it stay valid
            d.pop("top_logprobs")
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> GenerationSettings:
        known = {"max_new_tokens", "temperature", "top_p", "seed", "stop", "top_logprobs"}
        unknown = set(d) - known
        if unknown:
            raise LLMConfigError(
                f"unknown generation settings {sorted(unknown)}; valid: {', '.join(sorted(known))}"
            )
        return cls(**{k: (tuple(v) if k == "stop" else v) for k, v in d.items()})


@dataclass(frozen=True, kw_only=True)
class Completion:
    """One reply, with what a trace needs: timings, token counts, how it was produced.

    ``value`` is the constraint's parsed reply (a list of 7-int tuples, a list of skill labels)
    when a constraint was given, else None. ``attempts`` counts validate-and-retry rounds.
    """

    text: str
    model: str
    backend: str
    prompt_tokens: int | None = None
    completion_tokens: int | None = None
    latency_s: float = 0.0
    finish_reason: str | None = None
    cached_prefix_tokens: int = 0  # prompt tokens served from a reused KV cache
    prefill_s: float | None = None  # of latency_s, evaluating the prompt (None: not measured)
    attempts: int = 1
    errors: tuple[str, ...] = ()  # constraint errors of the earlier, rejected attempts
    guided: str | None = None  # how the grammar was enforced: "logits", "structured_outputs", ...
    replayed: bool = False
    value: Any = field(default=None, compare=False)
    # One entry per generated token when GenerationSettings.top_logprobs > 0 and the backend
    # gives them (dr_core.llm.logprobs); None otherwise.
    logprobs: tuple[TokenLogprobs, ...] | None = field(default=None, compare=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (``value`` is left out: it is re-parsed from ``text`` on replay)."""
        from dr_core.llm.token_logprobs import logprobs_to_list

        d = {f: getattr(self, f) for f in self.__dataclass_fields__ if f not in ("value", "logprobs")}
        d["errors"] = list(self.errors)
        if self.logprobs is not None:
            d["logprobs"] = logprobs_to_list(self.logprobs)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Completion:
        from dr_core.llm.token_logprobs import logprobs_from_list

        known = {f for f in cls.__dataclass_fields__ if f != "value"}
        kw = {k: v for k, v in d.items() if k in known}
        kw["errors"] = tuple(kw.get("errors", ()))
        kw["logprobs"] = logprobs_from_list(kw.get("logprobs"))
        return cls(**kw)


@runtime_checkable
class LLMClient(Protocol):
    """A chat model. ``complete`` never raises for a bad reply format silently: either the
    reply satisfies ``constraint`` (and ``Completion.value`` holds the parsed form) or
    :class:`~dr_core.llm.exceptions.ConstraintFailedError` is raised with every attempt."""

    name: str  # backend name as in the registry, e.g. "embedded"
    model: str  # model id or path

    def complete(
        self,
        messages: Sequence[ChatMessage],
        settings: GenerationSettings | None = None,
        constraint: OutputConstraint | None = None,
    ) -> Completion: ...


class ClientWrapper:
    """Base of a client that wraps another (record/replay, the greedy memo): it answers to the
    inner client's name and model, and passes other attributes (``count_tokens``, ...) through."""

    def __init__(self, inner: LLMClient):
        self.inner = inner
        self.name = inner.name
        self.model = inner.model

    def __getattr__(self, item: str) -> Any:
        return getattr(self.inner, item)

    def key(
        self,
        messages: Sequence[ChatMessage],
        settings: GenerationSettings,
        constraint: OutputConstraint | None,
    ) -> str:
        """The request key of this request to the inner client (see :func:`request_key`). The
        inner client's name and model are read now: a worker that falls back to another runtime
        renames itself."""
        return request_key(
            backend=self.inner.name,
            model=self.inner.model,
            messages=check_messages(messages),
            settings=settings,
            constraint=constraint,
        )


def decoding_text(clients: Sequence[Any], thread: int | None) -> str:
    """The first of ``clients`` decoding a request of ``thread``, as the dashboard says it
    ("decoded 37 of at most 389 tokens"), or "" when none of them counts."""
    for client in clients:
        get = getattr(client, "decode_progress", None)
        got = get(thread=thread) if callable(get) else None
        if got:
            return f"decoded {got[0]} of at most {got[1]} tokens"
    return ""


class BaseClient:
    """Shared validate-and-retry loop. Backends implement :meth:`_generate` (one attempt).

    After an invalid reply the rejected reply and the error are appended to the conversation
    and the model is asked again, at most ``max_attempts`` times in all (bounded, so a weak
    model cannot loop forever).
    """

    name: str = "base"
    model: str = ""
    _progress: tuple[int, int] | None = None  # (class defaults: a subclass may skip __init__)
    on_progress: Callable[[int, int], None] | None = None

    def __init__(self, *, max_attempts: int = 3):
        if max_attempts < 1:
            raise LLMConfigError(f"max_attempts must be >= 1, got {max_attempts}")
        self.max_attempts = max_attempts
        self._progress: tuple[int, int] | None = None
        # Told (tokens decoded so far, the most the reply may take) as a backend decodes; the
        # worker child forwards it to the dashboard's process.
        self.on_progress: Callable[[int, int], None] | None = None

    def decode_progress(self, thread: int | None = None) -> tuple[int, int] | None:
        """(tokens decoded so far, the most the reply may take) while a reply is decoded, else
        None (between requests, during prefill, and for backends that do not count). One
        request decodes at a time in a process, so ``thread`` (see WorkerLLM) is not needed."""
        return self._progress

    def _decoded(self, n: int, limit: int) -> None:
        """A backend's decoding loop reports its count (``n`` < 0: the reply is finished)."""
        self._progress = None if n < 0 else (int(n), int(limit))
        if self.on_progress is not None:
            self.on_progress(int(n), int(limit))

    def complete(
        self,
        messages: Sequence[ChatMessage],
        settings: GenerationSettings | None = None,
        constraint: OutputConstraint | None = None,
    ) -> Completion:
        """Generate a reply; with a constraint, validate it and retry with error feedback."""
        settings = settings or GenerationSettings()
        msgs = check_messages(messages)
        if constraint is None:
            return self._generate(msgs, settings, None)
        attempts: list[tuple[str, str]] = []
        completions: list[Completion] = []
        t0 = time.perf_counter()
        for _ in range(self.max_attempts):
            c = self._generate(msgs, settings, constraint)
            completions.append(c)
            try:
                value = constraint.validate(c.text)
            except ConstraintViolation as e:
                attempts.append((c.text, str(e)))
                msgs = [
                    *msgs,
                    ChatMessage(role="assistant", content=c.text),
                    ChatMessage(role="user", content=constraint.feedback(str(e))),
                ]
                continue
            return replace(
                c,
                value=value,
                attempts=len(completions),
                errors=tuple(err for _, err in attempts),
                latency_s=time.perf_counter() - t0,
                prompt_tokens=_sum(x.prompt_tokens for x in completions),
                completion_tokens=_sum(x.completion_tokens for x in completions),
            )
        detail = "; ".join(f"attempt {i + 1}: {err}" for i, (_, err) in enumerate(attempts))
        raise ConstraintFailedError(
            f"{self.name} ({self.model}) gave no reply matching {constraint.name} in "
            f"{self.max_attempts} attempt(s): {detail}",
            attempts=attempts,
            completions=completions,
        )

    def _generate(
        self,
        messages: list[ChatMessage],
        settings: GenerationSettings,
        constraint: OutputConstraint | None,
    ) -> Completion:
        raise NotImplementedError


def _sum(values: Any) -> int | None:
    vals = list(values)
    return None if any(v is None for v in vals) else int(sum(vals))


def check_messages(messages: Sequence[ChatMessage]) -> list[ChatMessage]:
    """Validate a conversation: non-empty, ChatMessage items, at most one leading system turn."""
    msgs = list(messages)
    if not msgs:
        raise LLMConfigError("a request needs at least one message")
    for i, m in enumerate(msgs):
        if not isinstance(m, ChatMessage):
            raise LLMConfigError(
                f"message {i} must be a ChatMessage, got {type(m).__name__}; build a pair with "
                "dr_core.llm.system_user(system, user)"
            )
        if m.role == "system" and i != 0:
            raise LLMConfigError(f"a system message may only come first, found one at position {i}")
    return msgs


def image_bytes(image: ImageInput, fmt: str = "PNG") -> bytes:
    """Encoded image bytes (PNG by default) of an array, bytes or file path."""
    if isinstance(image, bytes):
        return image
    if isinstance(image, Path):
        return image.read_bytes()
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] not in (3, 4) or arr.dtype != np.uint8:
        raise LLMConfigError(
            f"an image array must be H x W x 3 (or 4) uint8, got shape {arr.shape} dtype {arr.dtype}"
        )
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format=fmt)
    return buf.getvalue()


def image_digest(image: ImageInput) -> str:
    """Content hash of an image (raw pixels for arrays, file bytes otherwise)."""
    h = hashlib.sha256()
    if isinstance(image, np.ndarray):
        h.update(f"{image.shape}{image.dtype}".encode())
        h.update(np.ascontiguousarray(image).tobytes())
    else:
        h.update(image_bytes(image))
    return h.hexdigest()[:16]


def request_key(
    *,
    backend: str,
    model: str,
    messages: Sequence[ChatMessage],
    settings: GenerationSettings,
    constraint: OutputConstraint | None,
) -> str:
    """Stable hash of everything that determines a reply (record/replay key)."""
    payload = {
        "backend": backend,
        "model": model,
        "messages": [m.to_dict() for m in messages],
        "settings": settings.to_dict(),
        "constraint": constraint.key if constraint is not None else None,
    }
    blob = json.dumps(payload, sort_keys=True, ensure_ascii=False, separators=(",", ":"))
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()
