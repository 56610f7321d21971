"""Record and replay keyed by a hash of model + messages + settings + grammar."""

from __future__ import annotations

import json

import pytest

from dr_core.actions import ActionCodec
from dr_core.llm import (
    ActionListConstraint,
    BaseClient,
    Completion,
    ConstraintFailedError,
    GenerationSettings,
    LLMConfigError,
    RecordingClient,
    ReplayMissError,
    ReplyStore,
    request_key,
    system_user,
)

UPPER = ActionCodec.rlbench().upper  # the paper's RLBench grid: positions 0..99, angles 0..71


class Scripted(BaseClient):
    """A test double that answers from a list (the real thing would be a 7B model)."""

    name = "scripted"

    def __init__(self, replies, model="m1", **kw):
        super().__init__(**kw)
        self.model = model
        self.replies = list(replies)
        self.calls = 0

    def _generate(self, messages, settings, constraint):
        text = self.replies[min(self.calls, len(self.replies) - 1)]
        self.calls += 1
        return Completion(
            text=text, model=self.model, backend=self.name, prompt_tokens=3, completion_tokens=2
        )


MSGS = system_user("sys", "user")
OK = "[[1, 2, 3, 4, 5, 6, 1]]"


def test_record_then_replay_without_calling_the_model(tmp_path):
    path = tmp_path / "replies.jsonl"
    inner = Scripted([OK])
    rec = RecordingClient(inner, path, mode="auto")
    first = rec.complete(MSGS, None, ActionListConstraint(upper=UPPER))
    assert inner.calls == 1 and not first.replayed
    again = RecordingClient(Scripted(["never used"]), path, mode="replay").complete(
        MSGS, None, ActionListConstraint(upper=UPPER)
    )
    assert again.replayed and again.text == OK and again.value == ((1, 2, 3, 4, 5, 6, 1),)
    line = json.loads(path.read_text().splitlines()[0])
    assert line["request"]["messages"][1] == {"role": "user", "content": "user"}
    assert line["completion"]["text"] == OK


def test_replay_miss_says_how_to_record(tmp_path):
    rec = RecordingClient(Scripted([OK]), tmp_path / "r.jsonl", mode="replay")
    with pytest.raises(ReplayMissError, match="record mode 'auto' or 'record'"):
        rec.complete(MSGS)


def test_key_covers_model_messages_settings_and_grammar():
    s = GenerationSettings()
    base = dict(backend="b", model="m", messages=MSGS, settings=s, constraint=None)
    k = request_key(**base)
    assert k == request_key(**base)
    assert k != request_key(**{**base, "model": "m2"})
    assert k != request_key(**{**base, "messages": system_user("sys", "other")})
    assert k != request_key(**{**base, "settings": GenerationSettings(temperature=0.0)})
    assert k != request_key(**{**base, "constraint": ActionListConstraint(upper=UPPER)})
    assert request_key(
        **{**base, "constraint": ActionListConstraint(upper=UPPER, max_actions=3)}
    ) != request_key(**{**base, "constraint": ActionListConstraint(upper=UPPER, max_actions=4)})


def test_failures_are_recorded_and_replayed(tmp_path):
    path = tmp_path / "r.jsonl"
    with pytest.raises(ConstraintFailedError):
        RecordingClient(Scripted(["nope"], max_attempts=2), path).complete(
            MSGS, None, ActionListConstraint(upper=UPPER)
        )
    with pytest.raises(ConstraintFailedError, match="in 2 attempt") as ei:
        RecordingClient(Scripted([OK]), path, mode="replay").complete(
            MSGS, None, ActionListConstraint(upper=UPPER)
        )
    assert [a[0] for a in ei.value.attempts] == ["nope", "nope"]


def test_record_mode_always_calls_and_last_record_wins(tmp_path):
    path = tmp_path / "r.jsonl"
    RecordingClient(Scripted(["a"]), path, mode="record").complete(MSGS)
    RecordingClient(Scripted(["b"]), path, mode="record").complete(MSGS)
    assert len(path.read_text().splitlines()) == 2
    assert RecordingClient(Scripted(["x"]), path, mode="replay").complete(MSGS).text == "b"


def test_bad_files_and_modes(tmp_path):
    bad = tmp_path / "bad.jsonl"
    bad.write_text("not json\n")
    with pytest.raises(LLMConfigError, match="bad.jsonl:1 is not a recorded reply"):
        ReplyStore(bad)
    with pytest.raises(LLMConfigError, match="auto, record, replay"):
        RecordingClient(Scripted([OK]), tmp_path / "r.jsonl", mode="play")
