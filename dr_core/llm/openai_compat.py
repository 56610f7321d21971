"""OpenAI-compatible chat endpoint (vLLM, SGLang, Ollama, llama.cpp server, ...).

Standard library HTTP only (urllib): no SDK to install. Settings come from arguments or the
environment: ``DR_LLM_BASE_URL`` (e.g. ``http://127.0.0.1:8000/v1``), ``DR_LLM_MODEL``,
``DR_LLM_API_KEY``.

Grammar enforcement for a constrained request (``guided``), every form built from the
constraint's one grammar (:mod:`dr_core.llm.constraints`):

- ``"json_schema"``: the standard structured output, ``response_format`` ``{"type":
  "json_schema", "json_schema": {"name", "schema", "strict"}}`` (vLLM, SGLang, llama.cpp's
  ``llama-server``, Ollama, LM Studio; OpenAI's own API wants an object at the root and refuses
  it). The reply is JSON: ``[[...7 ints], ...]`` for actions (the same text the action parser
  reads) and ``["Reach[cup]", ...]`` for plans;
- ``"grammar"``: llama.cpp's ``grammar`` field with the GBNF (``llama-server`` and
  llama-cpp-python's ``python -m llama_cpp.server``, which refuses ``json_schema``). It comes
  before ``json_object``: it is the grammar itself rather than a conversion of the schema, and
  llama-cpp-python's server decodes it faster;
- ``"json_object"``: ``{"type": "json_object", "schema": ...}``, the older llama.cpp form of a
  schema;
- ``"structured_outputs"``: vLLM >= 0.12, ``{"structured_outputs": {"regex": ...}}``;
- ``"guided_regex"``: older vLLM, ``{"guided_regex": ...}``;
- ``"off"``: send nothing extra;
- ``"auto"`` (default): try them in that order. A mode is passed over when the server rejects
  the request (HTTP 400/422/500) or ignores it: a server that accepts unknown fields silently
  answers free text, so a reply that is not exactly in the grammar (plain or JSON form; a reply
  cut off by the token limit counts when it is the start of one) means "not honoured". The mode
  that worked is kept per server, model and kind of constraint (:func:`detected_mode`), for
  every client of that server in the process, and named in ``Completion.guided``.

With ``GenerationSettings(top_logprobs=k)`` the request asks for ``logprobs`` /
``top_logprobs`` and ``Completion.logprobs`` holds what the server gives (None where it gives
none; a server that refuses the fields is asked again without them).

Whatever the mode, the reply is validated and a bad one is retried with the error fed back
(bounded by ``max_attempts``), so a server that honours none of the forms still gives valid
replies or a clear :class:`~dr_core.llm.exceptions.ConstraintFailedError`.
"""

from __future__ import annotations

import base64
import json
import os
import socket
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Mapping
from typing import Any

from dr_core.llm.base import BaseClient, ChatMessage, Completion, GenerationSettings, image_bytes
from dr_core.llm.constraints import OutputConstraint
from dr_core.llm.exceptions import LLMConfigError, LLMConnectionError, LLMServerError, LLMTimeoutError
from dr_core.llm.logprobs import from_openai, requested

ENV_BASE_URL = "DR_LLM_BASE_URL"
ENV_MODEL = "DR_LLM_MODEL"
ENV_API_KEY = "DR_LLM_API_KEY"
# The order "auto" tries: the standard form first, each server's own after it.
AUTO_ORDER = ("json_schema", "grammar", "json_object", "structured_outputs", "guided_regex", "off")
GUIDED_MODES = ("auto", *AUTO_ORDER)
_RETRY_STATUS = (429, 500, 502, 503, 504)
# A server without (this form of) guided decoding answers 400/422; llama-cpp-python's server
# answers 500 to a request its model refuses (``response_format`` of type json_schema).
_REJECT_STATUS = (400, 422, 500)

_DETECTED: dict[tuple[str, str, str], str] = {}
_DETECTED_LOCK = threading.Lock()


def detected_mode(base_url: str, model: str, constraint_name: str) -> str | None:
    """The guided mode that "auto" found to work for this server, model and constraint kind."""
    with _DETECTED_LOCK:
        return _DETECTED.get((base_url.rstrip("/"), model, constraint_name))


def forget_detected() -> None:
    """Forget every detected mode (a server was restarted with other settings)."""
    with _DETECTED_LOCK:
        _DETECTED.clear()


def guided_fields(mode: str, constraint: OutputConstraint) -> dict[str, Any]:
    """The request-body fields that ask the server to hold the reply to ``constraint``.

    Empty for ``"off"`` and for a form the constraint cannot give (a constraint without
    ``json_schema`` / ``gbnf``)."""
    try:
        if mode == "json_schema":
            schema = {"name": constraint.name, "schema": constraint.json_schema(), "strict": True}
            return {"response_format": {"type": "json_schema", "json_schema": schema}}
        if mode == "json_object":
            return {"response_format": {"type": "json_object", "schema": constraint.json_schema()}}
        if mode == "grammar":
            return {"grammar": constraint.gbnf}
    except (AttributeError, NotImplementedError):
        return {}
    if mode == "structured_outputs":
        return {"structured_outputs": {"regex": constraint.regex}}
    if mode == "guided_regex":
        return {"guided_regex": constraint.regex}
    return {}


def honoured(constraint: OutputConstraint, text: str, finish_reason: str | None, cut: bool) -> bool:
    """Whether a reply shows the server enforced the constraint: exactly in the grammar, or
    the start of such a reply when it was cut off (token limit, a stop string)."""
    complies = getattr(constraint, "complies", None)
    if complies is None:  # a constraint without a grammar check: trust a valid reply
        try:
            constraint.validate(text)
        except Exception:  # noqa: BLE001 - any failure means "not shown to be honoured"
            return False
        return True
    return bool(complies(text, partial=cut or finish_reason == "length"))


def message_payload(m: ChatMessage) -> dict[str, Any]:
    """One message in the OpenAI chat format; images become base64 PNG data URLs."""
    if not m.images:
        return {"role": m.role, "content": m.content}
    parts: list[dict[str, Any]] = [{"type": "text", "text": m.content}]
    for im in m.images:
        data = base64.b64encode(image_bytes(im)).decode("ascii")
        parts.append({"type": "image_url", "image_url": {"url": f"data:image/png;base64,{data}"}})
    return {"role": m.role, "content": parts}


class OpenAICompatClient(BaseClient):
    """Chat completions over HTTP. Every failure becomes a :class:`~dr_core.llm.LLMError`."""

    name = "openai"

    def __init__(
        self,
        *,
        base_url: str | None = None,
        model: str | None = None,
        api_key: str | None = None,
        timeout_s: float = 120.0,
        guided: str = "auto",
        max_attempts: int = 3,
        http_retries: int = 1,
        retry_backoff_s: float = 1.0,
        extra_body: Mapping[str, Any] | None = None,
    ):
        super().__init__(max_attempts=max_attempts)
        base_url = base_url or os.environ.get(ENV_BASE_URL)
        model = model or os.environ.get(ENV_MODEL)
        if not base_url:
            raise LLMConfigError(
                f"the openai backend needs a base URL: pass base_url or set {ENV_BASE_URL} "
                "(e.g. http://127.0.0.1:8000/v1 for vLLM)"
            )
        if not base_url.startswith(("http://", "https://")):
            raise LLMConfigError(f"base_url must start with http:// or https://, got {base_url!r}")
        if not model:
            raise LLMConfigError(f"the openai backend needs a model name: pass model or set {ENV_MODEL}")
        if guided not in GUIDED_MODES:
            raise LLMConfigError(f"guided must be one of {', '.join(GUIDED_MODES)}, got {guided!r}")
        if timeout_s <= 0:
            raise LLMConfigError(f"timeout_s must be positive, got {timeout_s}")
        self.base_url = base_url.rstrip("/")
        self.model = model
        self.api_key = api_key if api_key is not None else os.environ.get(ENV_API_KEY)
        self.timeout_s = float(timeout_s)
        self.guided = guided
        self.http_retries = max(0, int(http_retries))
        self.retry_backoff_s = retry_backoff_s
        self.extra_body = dict(extra_body or {})
        self.probes: list[tuple[str, str]] = []  # (mode, outcome) of each mode "auto" passed over
        self._logprobs_refused = False

    def __repr__(self) -> str:
        return f"OpenAICompatClient(base_url={self.base_url!r}, model={self.model!r}, guided={self.guided!r})"

    # -- HTTP -------------------------------------------------------------------------------
    def _post(self, path: str, body: Mapping[str, Any], *, probing: bool = False) -> dict[str, Any]:
        url = f"{self.base_url}{path}"
        data = json.dumps(body).encode("utf-8")
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        for attempt in range(self.http_retries + 1):
            req = urllib.request.Request(url, data=data, headers=headers, method="POST")
            try:
                with urllib.request.urlopen(req, timeout=self.timeout_s) as resp:
                    raw = resp.read()
                break
            except urllib.error.HTTPError as e:
                text = _read_body(e)
                # A probe's 500 is the server refusing a form, not an overload: no retry.
                if (
                    e.code in _RETRY_STATUS
                    and attempt < self.http_retries
                    and not (probing and e.code == 500)
                ):
                    time.sleep(self.retry_backoff_s * 2**attempt)
                    continue
                raise LLMServerError(
                    f"{url} answered HTTP {e.code}: {_error_message(text) or e.reason}",
                    status=e.code,
                    body=text,
                ) from None
            except urllib.error.URLError as e:
                if isinstance(e.reason, TimeoutError | socket.timeout):
                    raise LLMTimeoutError(f"{url} did not answer within {self.timeout_s:g} s") from None
                raise LLMConnectionError(
                    f"cannot reach {url}: {e.reason}. Is the server running? (set {ENV_BASE_URL})"
                ) from None
            except TimeoutError:
                raise LLMTimeoutError(f"{url} did not answer within {self.timeout_s:g} s") from None
            except (ConnectionError, OSError) as e:
                raise LLMConnectionError(f"connection to {url} failed: {e}") from None
        try:
            reply = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            raise LLMServerError(
                f"{url} answered with something that is not JSON: {raw[:200]!r}",
                body=raw[:2000].decode("utf-8", "replace"),
            ) from None
        if not isinstance(reply, dict):
            raise LLMServerError(f"{url} answered JSON that is not an object: {str(reply)[:200]}")
        return reply

    def _body(self, messages: list[ChatMessage], settings: GenerationSettings) -> dict[str, Any]:
        body: dict[str, Any] = {
            "model": self.model,
            "messages": [message_payload(m) for m in messages],
            "max_tokens": settings.max_new_tokens,
            "temperature": settings.temperature,
            "top_p": settings.top_p,
        }
        if settings.seed is not None:
            body["seed"] = settings.seed
        if settings.stop:
            body["stop"] = list(settings.stop)
        if requested(settings) and not self._logprobs_refused:
            body.update(logprobs=True, top_logprobs=requested(settings))
        body.update(self.extra_body)
        return body

    def _chat(self, body: dict[str, Any], *, probing: bool = False) -> dict[str, Any]:
        """POST a chat request; a server that refuses ``logprobs`` is asked again without them
        (and not asked for them again): they are a debugging aid, never worth a failed reply."""
        try:
            return self._post("/chat/completions", body, probing=probing)
        except LLMServerError as e:
            if "logprobs" not in body or e.status not in _REJECT_STATUS:
                raise
            plain = {k: v for k, v in body.items() if k not in ("logprobs", "top_logprobs")}
            reply = self._post("/chat/completions", plain, probing=probing)
            self._logprobs_refused = True
            return reply

    def _generate(
        self,
        messages: list[ChatMessage],
        settings: GenerationSettings,
        constraint: OutputConstraint | None,
    ) -> Completion:
        body = self._body(messages, settings)
        t0 = time.perf_counter()
        if constraint is None:
            return self._completion(self._chat(body), None, time.perf_counter() - t0)
        key = (self.base_url, self.model, constraint.name)
        known = detected_mode(*key) if self.guided == "auto" else self.guided
        modes = [known] if known else list(AUTO_ORDER)
        for i, mode in enumerate(modes):
            extra = guided_fields(mode, constraint)
            if mode != "off" and not extra:
                if known is not None:
                    raise LLMConfigError(
                        f"guided={mode!r} needs a constraint with that form; {constraint.name} has "
                        "none (use guided='auto')"
                    )
                continue  # this constraint has no such form: try the next
            last = i + 1 == len(modes)
            try:
                reply = self._chat({**body, **extra}, probing=known is None and bool(extra))
            except LLMServerError as e:
                # A server without (this form of) guided decoding rejects the field: try the next.
                if known is None and extra and e.status in _REJECT_STATUS and not last:
                    self.probes.append((mode, f"rejected: HTTP {e.status} {str(e)[:160]}"))
                    continue
                raise
            c = self._completion(reply, mode if extra else None, time.perf_counter() - t0)
            if known is None:
                if (
                    extra
                    and not last
                    and not honoured(constraint, c.text, c.finish_reason, bool(settings.stop))
                ):
                    self.probes.append((mode, f"ignored: {c.text[:80]!r}"))
                    continue
                with _DETECTED_LOCK:
                    _DETECTED[key] = mode
            return c
        raise AssertionError("unreachable: the last guided mode returns or re-raises")

    def _completion(self, reply: dict[str, Any], guided: str | None, latency: float) -> Completion:
        try:
            choice = reply["choices"][0]
            content = choice["message"].get("content")
        except (KeyError, IndexError, TypeError, AttributeError):
            raise LLMServerError(
                f"the reply is not a chat completion (no choices[0].message): {json.dumps(reply)[:300]}",
                body=json.dumps(reply)[:2000],
            ) from None
        if content is None:
            content = ""
        if isinstance(content, list):  # some servers return content parts
            content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
        usage = reply.get("usage") or {}
        cached = (usage.get("prompt_tokens_details") or {}).get("cached_tokens") or 0
        return Completion(
            text=str(content),
            model=str(reply.get("model") or self.model),
            backend=self.name,
            prompt_tokens=usage.get("prompt_tokens"),
            completion_tokens=usage.get("completion_tokens"),
            latency_s=latency,
            finish_reason=choice.get("finish_reason"),
            cached_prefix_tokens=int(cached),
            guided=guided,
            logprobs=from_openai(choice.get("logprobs"), str(content)),
        )


def _read_body(e: urllib.error.HTTPError) -> str:
    try:
        return e.read().decode("utf-8", "replace")[:4000]
    except Exception:  # noqa: BLE001 - the body is only for the message
        return ""


def _error_message(text: str) -> str:
    """The server's own error text from an OpenAI/vLLM/FastAPI style error body."""
    try:
        d = json.loads(text)
    except (json.JSONDecodeError, TypeError):
        return text.strip()[:300]
    if isinstance(d, dict):
        err = d.get("error")
        if isinstance(err, dict) and err.get("message"):
            return str(err["message"])[:300]
        for k in ("error", "detail", "message"):
            if d.get(k):
                return str(d[k])[:300]
    return text.strip()[:300]
