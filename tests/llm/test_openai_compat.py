"""The OpenAI-compatible client against a real HTTP server on 127.0.0.1 with recorded replies."""

from __future__ import annotations

import base64
import json
import socket
import sys
from pathlib import Path

import numpy as np
import pytest

from dr_core.actions import ActionCodec
from dr_core.llm import (
    ActionListConstraint,
    ChatMessage,
    ConstraintFailedError,
    GenerationSettings,
    LLMConfigError,
    LLMConnectionError,
    LLMServerError,
    LLMTimeoutError,
    SkillPlanConstraint,
    make_llm,
    system_user,
)
from dr_core.llm.openai_compat import (
    ENV_API_KEY,
    ENV_BASE_URL,
    ENV_MODEL,
    OpenAICompatClient,
    detected_mode,
    guided_fields,
)

UPPER = ActionCodec.rlbench().upper  # the paper's RLBench grid: positions 0..99, angles 0..71

RECORDED = Path(__file__).resolve().parents[1] / "fixtures" / "recorded"
REC = json.loads((RECORDED / "openai_replies.json").read_text(encoding="utf-8"))
MSGS = system_user("You output robot actions.", "Instruction: pick up the cube")


def client(url, **kw):
    kw.setdefault("http_retries", 0)
    return OpenAICompatClient(base_url=url, model="Qwen/Qwen2.5-7B-Instruct", **kw)


def test_reply_fields_and_request_body(stub):
    s = stub([{"body": REC["actions_ok"]}])
    c = client(s.url, api_key="sk-test").complete(
        MSGS, GenerationSettings(max_new_tokens=64, temperature=0.1, seed=7, stop=("\n\n",))
    )
    assert c.text.startswith("[[52, 41, 12")
    assert (c.prompt_tokens, c.completion_tokens, c.cached_prefix_tokens) == (1834, 33, 1792)
    assert c.finish_reason == "stop" and c.backend == "openai" and c.guided is None
    req = s.requests[0]
    assert req["path"] == "/v1/chat/completions"
    assert req["headers"]["Authorization"] == "Bearer sk-test"
    body = req["body"]
    assert body["messages"] == [
        {"role": "system", "content": "You output robot actions."},
        {"role": "user", "content": "Instruction: pick up the cube"},
    ]
    assert (body["max_tokens"], body["temperature"], body["seed"], body["stop"]) == (64, 0.1, 7, ["\n\n"])
    assert "structured_outputs" not in body and "guided_regex" not in body  # no constraint, no guide


def test_constrained_request_sends_a_json_schema_response_format_first(stub):
    s = stub([{"body": REC["actions_ok"]}])
    con = ActionListConstraint(upper=UPPER, max_actions=10)
    c = client(s.url).complete(MSGS, None, con)
    assert c.value == ((52, 41, 12, 36, 18, 36, 1), (52, 41, 5, 36, 18, 36, 0))
    assert c.guided == "json_schema"
    rf = s.requests[0]["body"]["response_format"]
    assert rf == {"type": "json_schema", "json_schema": {"name": "action_list", "schema": con.json_schema(),
                                                         "strict": True}}  # fmt: skip
    assert "structured_outputs" not in s.requests[0]["body"] and "grammar" not in s.requests[0]["body"]


def test_auto_guided_falls_back_when_the_server_rejects_the_field(stub):
    s = stub(
        [
            {"status": 400, "body": REC["vllm_bad_request_unknown_field"]},  # json_schema refused
            {"body": REC["actions_ok"]},  # json_object accepted
            {"body": REC["actions_ok"]},
        ]
    )
    cl = client(s.url)
    con = ActionListConstraint(upper=UPPER)
    c = cl.complete(MSGS, None, con)
    assert c.guided == "grammar" and c.value
    assert s.requests[1]["body"]["grammar"] == con.gbnf and "response_format" not in s.requests[1]["body"]
    assert cl.probes[0][0] == "json_schema" and "HTTP 400" in cl.probes[0][1]
    cl.complete(MSGS, None, con)  # the mode that worked is remembered: one request, no retry
    assert len(s.requests) == 3 and "grammar" in s.requests[2]["body"]


def test_guided_off_validates_and_retries_with_the_error_fed_back(stub):
    s = stub([{"body": REC["actions_out_of_range"]}, {"body": REC["actions_prose"]}])
    c = client(s.url, guided="off").complete(MSGS, None, ActionListConstraint(upper=UPPER))
    assert c.value == ((52, 41, 12, 36, 18, 36, 1),)
    assert c.attempts == 2 and "ix=152 is out of range 0..99" in c.errors[0]
    retry = s.requests[1]["body"]["messages"]
    assert retry[-2] == {"role": "assistant", "content": "[[152, 41, 12, 36, 18, 36, 1]]"}
    assert "ix=152 is out of range" in retry[-1]["content"] and retry[-1]["role"] == "user"
    assert "structured_outputs" not in s.requests[0]["body"]


def test_retries_are_bounded(stub):
    s = stub([{"body": REC["actions_out_of_range"]}])
    with pytest.raises(ConstraintFailedError, match="in 2 attempt") as ei:
        client(s.url, guided="off", max_attempts=2).complete(MSGS, None, ActionListConstraint(upper=UPPER))
    assert len(s.requests) == 2 and len(ei.value.attempts) == 2
    assert ei.value.attempts[0][0] == "[[152, 41, 12, 36, 18, 36, 1]]"


def test_http_error_message_comes_from_the_server(stub):
    s = stub([{"status": 404, "body": REC["openai_error"]}])
    with pytest.raises(LLMServerError, match=r"HTTP 404: The model `qwen-typo` does not exist") as ei:
        client(s.url).complete(MSGS)
    assert ei.value.status == 404


def test_overloaded_server_is_retried_then_reported(stub):
    s = stub([{"status": 503, "body": REC["server_overloaded"]}, {"body": REC["actions_ok"]}])
    assert client(s.url, http_retries=1, retry_backoff_s=0.01).complete(MSGS).text.startswith("[[52")
    s2 = stub([{"status": 503, "body": REC["server_overloaded"]}])
    with pytest.raises(LLMServerError, match="HTTP 503: Service Unavailable"):
        client(s2.url, http_retries=1, retry_backoff_s=0.01).complete(MSGS)
    assert len(s2.requests) == 2


def test_timeout(stub):
    s = stub([{"body": REC["actions_ok"], "delay_s": 1.0}])
    with pytest.raises(LLMTimeoutError, match=r"did not answer within 0.2 s"):
        client(s.url, timeout_s=0.2).complete(MSGS)


def test_connection_refused():
    with socket.socket() as sock:  # a port that was free a moment ago and has no server now
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    with pytest.raises(LLMConnectionError, match=rf"cannot reach http://127.0.0.1:{port}/v1.*{ENV_BASE_URL}"):
        client(f"http://127.0.0.1:{port}/v1").complete(MSGS)


@pytest.mark.parametrize(
    ("body", "message"),
    [("<html>Bad gateway</html>", "not JSON"), ({"object": "list", "data": []}, "not a chat completion")],
)
def test_malformed_replies(stub, body, message):
    s = stub([{"body": body}])
    with pytest.raises(LLMServerError, match=message):
        client(s.url).complete(MSGS)


def test_images_are_sent_as_png_data_urls(stub, chat_reply):
    s = stub([{"body": chat_reply("Grasp[cup]")}])
    img = np.zeros((8, 6, 3), dtype=np.uint8)
    client(s.url).complete([ChatMessage(role="user", content="label?", images=(img, img))])
    parts = s.requests[0]["body"]["messages"][0]["content"]
    assert parts[0] == {"type": "text", "text": "label?"}
    assert len(parts) == 3
    url = parts[1]["image_url"]["url"]
    assert url.startswith("data:image/png;base64,")
    assert base64.b64decode(url.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"


def test_settings_from_the_environment(monkeypatch, stub, chat_reply):
    s = stub([{"body": chat_reply("ok")}])
    monkeypatch.setenv(ENV_BASE_URL, s.url)
    monkeypatch.setenv(ENV_MODEL, "env-model")
    monkeypatch.setenv(ENV_API_KEY, "sk-env")
    cl = make_llm("openai")
    assert (cl.model, cl.base_url) == ("env-model", s.url)
    cl.complete(MSGS)
    assert s.requests[0]["body"]["model"] == "env-model"
    assert s.requests[0]["headers"]["Authorization"] == "Bearer sk-env"


def test_configuration_errors(monkeypatch):
    monkeypatch.delenv(ENV_BASE_URL, raising=False)
    monkeypatch.delenv(ENV_MODEL, raising=False)
    with pytest.raises(LLMConfigError, match=ENV_BASE_URL):
        OpenAICompatClient(model="m")
    with pytest.raises(LLMConfigError, match=ENV_MODEL):
        OpenAICompatClient(base_url="http://127.0.0.1:1/v1")
    with pytest.raises(LLMConfigError, match="auto, json_schema, grammar, json_object, structured_outputs"):
        OpenAICompatClient(base_url="http://x/v1", model="m", guided="json")
    with pytest.raises(LLMConfigError, match="http:// or https://"):
        OpenAICompatClient(base_url="127.0.0.1:8000", model="m")


# -- structured outputs: which form each kind of server gets ------------------------------------

ACTIONS_JSON = "[[52, 41, 12, 36, 18, 36, 1],\n [52, 41, 5, 36, 18, 36, 0]]"
ACTIONS_PLAIN = "[[52, 41, 12, 36, 18, 36, 1], [52, 41, 5, 36, 18, 36, 0]]"
ACTIONS = ((52, 41, 12, 36, 18, 36, 1), (52, 41, 5, 36, 18, 36, 0))
PLAN_JSON = '["Reach[red_block]", "Grasp[red_block]", "Place[red_block, plate]"]'
PLAN_PLAIN = "Reach[red_block], Grasp[red_block], Place[red_block, plate]"

# (what the server enforces, what it refuses with an HTTP error) -> the form "auto" settles on
# and the requests it takes to find it. Fields outside both sets are silently ignored.
SERVERS = {
    "openai-style (LM Studio, Ollama, llama-server)": ({"json_schema"}, set(), "json_schema", 1),
    "llama-cpp-python server": ({"json_object", "grammar"}, {"json_schema"}, "grammar", 2),
    "json_object schema only": ({"json_object"}, set(), "json_object", 3),
    "vllm fields only": ({"structured_outputs", "guided_regex"}, set(), "structured_outputs", 4),
    "older vllm": ({"guided_regex"}, {"structured_outputs"}, "guided_regex", 5),
}


@pytest.fixture
def structured(stub):
    """``structured(**kw)`` -> a started StructuredServer (stopped after the test)."""
    pytest.importorskip("jsonschema")
    mod = sys.modules["openai_stub"]  # loaded by the stub fixture (the tests tree is no package)
    servers = []

    def start(**kw):
        s = mod.StructuredServer(**kw).__enter__()
        servers.append(s)
        return s

    yield start
    for s in servers:
        s.__exit__(None, None, None)


def plan_constraint():
    return SkillPlanConstraint(objects=["red_block", "plate"], max_steps=5)


@pytest.mark.parametrize("server", list(SERVERS))
@pytest.mark.parametrize("kind", ["actions", "plan"])
def test_auto_finds_the_form_each_server_enforces(structured, server, kind):
    honours, rejects, mode, n_requests = SERVERS[server]
    if kind == "actions":
        con, json_reply, plain_reply, value = (
            ActionListConstraint(upper=UPPER, max_actions=4),
            ACTIONS_JSON,
            ACTIONS_PLAIN,
            ACTIONS,
        )
    else:
        con, json_reply, plain_reply = plan_constraint(), PLAN_JSON, PLAN_PLAIN
        value = tuple(SkillPlanConstraint(objects=["red_block", "plate"]).validate(PLAN_PLAIN))
    s = structured(honours=honours, rejects=rejects, json_reply=json_reply, plain_reply=plain_reply)
    cl = client(s.url)
    c = cl.complete(MSGS, None, con)
    assert (c.guided, c.value, c.attempts) == (mode, value, 1)
    assert len(s.requests) == n_requests and s.modes[-1] == mode
    assert [m for m, _ in cl.probes] == list(s.modes[:-1])  # every form passed over is reported
    assert detected_mode(s.url, cl.model, con.name) == mode
    # Remembered per server: a new client of the same server asks with that form at once.
    c2 = client(s.url).complete(MSGS, None, con)
    assert c2.guided == mode and len(s.requests) == n_requests + 1 and s.modes[-1] == mode


def test_a_server_that_enforces_nothing_ends_on_validate_and_retry(structured):
    s = structured(honours=set(), json_reply="", plain_reply="", free_reply="Sure! " + ACTIONS_PLAIN)
    cl = client(s.url)
    c = cl.complete(MSGS, None, ActionListConstraint(upper=UPPER))
    assert c.guided is None and c.value == ACTIONS  # the lenient parser still reads it
    assert s.modes == ["json_schema", "grammar", "json_object", "structured_outputs", "guided_regex", "off"]
    assert all(outcome.startswith("ignored") for _, outcome in cl.probes)
    assert detected_mode(s.url, cl.model, "action_list") == "off"
    client(s.url).complete(MSGS, None, ActionListConstraint(upper=UPPER))
    assert s.modes[-1] == "off" and len(s.modes) == 7


def test_a_reply_cut_off_by_the_token_limit_still_shows_the_form_is_honoured(stub, chat_reply):
    cut = chat_reply("[[52, 41, 12, 36, 18")
    cut["choices"][0]["finish_reason"] = "length"
    s = stub([{"body": cut}, {"body": chat_reply(ACTIONS_PLAIN)}])
    c = client(s.url).complete(MSGS, None, ActionListConstraint(upper=UPPER))
    # The start of a valid reply: json_schema was honoured, kept, and the retry used it again.
    assert c.guided == "json_schema" and c.attempts == 2 and c.value == ACTIONS
    assert [r["body"]["response_format"]["type"] for r in s.requests] == ["json_schema", "json_schema"]


def test_prose_around_a_list_does_not_count_as_honoured(stub, chat_reply):
    s = stub([{"body": chat_reply("Sure! " + ACTIONS_PLAIN)}, {"body": chat_reply(ACTIONS_PLAIN)}])
    c = client(s.url).complete(MSGS, None, ActionListConstraint(upper=UPPER))
    assert c.guided == "grammar" and len(s.requests) == 2


def test_a_fixed_mode_sends_only_its_own_field(stub, chat_reply):
    s = stub([{"body": chat_reply(PLAN_PLAIN)}])
    con = plan_constraint()
    c = client(s.url, guided="grammar").complete(MSGS, None, con)
    assert c.guided == "grammar" and [str(x) for x in c.value][0] == "Reach[red_block]"
    body = s.requests[0]["body"]
    assert body["grammar"] == con.gbnf and body["grammar"].startswith("root ::= ")
    assert "response_format" not in body and "structured_outputs" not in body


def test_guided_fields_of_every_mode():
    con = plan_constraint()
    assert guided_fields("off", con) == {}
    assert guided_fields("json_object", con)["response_format"]["schema"]["items"]["pattern"].startswith("^(")
    assert guided_fields("structured_outputs", con) == {"structured_outputs": {"regex": con.regex}}
    assert guided_fields("guided_regex", con) == {"guided_regex": con.regex}

    class RegexOnly:  # a constraint with a regex but no schema or GBNF: those forms are skipped
        name, regex = "regex_only", "a+"

    assert guided_fields("json_schema", RegexOnly()) == {} and guided_fields("grammar", RegexOnly()) == {}


def test_a_probe_refused_with_http_500_is_not_retried(structured):
    # llama-cpp-python's server answers its request validation errors with HTTP 500.
    s = structured(honours={"grammar"}, rejects={"json_schema"}, reject_status=500,
                   json_reply="", plain_reply=ACTIONS_PLAIN)  # fmt: skip
    c = client(s.url, http_retries=2, retry_backoff_s=5.0).complete(
        MSGS, None, ActionListConstraint(upper=UPPER)
    )
    assert c.guided == "grammar" and s.modes == ["json_schema", "grammar"]
