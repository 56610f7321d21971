"""A real HTTP server on 127.0.0.1 that answers like an OpenAI-compatible endpoint with
scripted (recorded) replies, and keeps every request it received.

:class:`StructuredServer` models how real servers treat the structured-output fields: each
enforces some forms, refuses some with an HTTP error, and silently ignores the rest."""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Callable, Collection
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

RECORDED = Path(__file__).resolve().parents[1] / "fixtures" / "recorded"


def load_recorded(name: str) -> Any:
    return json.loads((RECORDED / name).read_text(encoding="utf-8"))


def chat_reply(
    content: str, *, model: str = "stub-model", prompt_tokens: int = 10, completion_tokens: int = 5
):
    """An OpenAI chat.completion body."""
    return {
        "id": "chatcmpl-stub",
        "object": "chat.completion",
        "model": model,
        "choices": [
            {"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": "stop"}
        ],
        "usage": {"prompt_tokens": prompt_tokens, "completion_tokens": completion_tokens,
                  "total_tokens": prompt_tokens + completion_tokens},
    }  # fmt: skip


class StubServer:
    """Scripted replies: each is ``{"status": int, "body": dict|str, "delay_s": float}``;
    when the script runs out the last reply repeats."""

    def __init__(self, replies: list[dict[str, Any]], respond: Callable[[dict], dict] | None = None):
        self.replies = list(replies)
        self.requests: list[dict[str, Any]] = []
        self.respond = respond or self.scripted
        stub = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:  # keep test output clean
                pass

            def do_POST(self) -> None:  # noqa: N802 - http.server's name
                n = int(self.headers.get("Content-Length", 0))
                body = json.loads(self.rfile.read(n) or b"{}")
                stub.requests.append({"path": self.path, "headers": dict(self.headers), "body": body})
                r = stub.respond(body)
                time.sleep(r.get("delay_s", 0))
                payload = r.get("body", {})
                data = payload.encode() if isinstance(payload, str) else json.dumps(payload).encode()
                try:
                    self.send_response(r.get("status", 200))
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up (timeout tests)

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.thread = threading.Thread(
            target=self.server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True
        )

    def scripted(self, body: dict) -> dict[str, Any]:
        return self.replies[min(len(self.requests) - 1, len(self.replies) - 1)]

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server.server_address[1]}/v1"

    def __enter__(self) -> StubServer:
        self.thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.server.shutdown()
        self.server.server_close()


def request_mode(body: dict[str, Any]) -> str:
    """Which structured-output form a request asks for (as the client names them)."""
    rf = body.get("response_format")
    if isinstance(rf, dict):
        return str(rf.get("type"))
    for k in ("grammar", "structured_outputs", "guided_regex"):
        if k in body:
            return k
    return "off"


class StructuredServer(StubServer):
    """A server that enforces the forms in ``honours``, answers ``reject_status`` to those in
    ``rejects`` and ignores every other field (as servers with permissive request models do).

    An enforced reply is ``json_reply`` for the JSON-schema forms and ``plain_reply`` for the
    grammar/regex ones; before answering, the stub checks it against what the request sent
    (``jsonschema`` for a schema, ``re.fullmatch`` for a regex), so a wrong schema or regex
    fails the test with HTTP 500. An ignored request gets ``free_reply``, as from a model
    writing unconstrained text.
    """

    def __init__(
        self,
        *,
        honours: Collection[str],
        rejects: Collection[str] = (),
        json_reply: str,
        plain_reply: str,
        free_reply: str = "Sure! Here is what you asked for.",
        reject_status: int = 422,
    ):
        super().__init__([], respond=self.structured)
        self.honours, self.rejects = set(honours), set(rejects)
        self.json_reply, self.plain_reply, self.free_reply = json_reply, plain_reply, free_reply
        self.reject_status = reject_status
        self.modes: list[str] = []  # the form of each request, in order

    def structured(self, body: dict[str, Any]) -> dict[str, Any]:
        mode = request_mode(body)
        self.modes.append(mode)
        if mode in self.rejects:
            return {"status": self.reject_status, "body": {"detail": f"unsupported: {mode}"}}
        if mode not in self.honours:
            return {"body": chat_reply(self.free_reply)}
        text = self.json_reply if mode in ("json_schema", "json_object") else self.plain_reply
        problem = _check(mode, body, text)
        if problem:
            return {"status": 500, "body": {"error": {"message": f"stub: {problem}"}}}
        return {"body": chat_reply(text)}


def _check(mode: str, body: dict[str, Any], text: str) -> str:
    if mode in ("json_schema", "json_object"):
        import jsonschema

        rf = body["response_format"]
        schema = rf["json_schema"]["schema"] if mode == "json_schema" else rf["schema"]
        try:
            jsonschema.validate(json.loads(text), schema)
        except jsonschema.ValidationError as e:
            return f"the reply does not match the schema sent: {e.message}"
    elif mode in ("structured_outputs", "guided_regex"):
        regex = body["structured_outputs"]["regex"] if mode == "structured_outputs" else body["guided_regex"]
        if not re.fullmatch(regex, text):
            return "the reply does not match the regex sent"
    elif mode == "grammar" and not body["grammar"].startswith("root ::= "):
        return "the grammar is not GBNF with a root rule"
    return ""
