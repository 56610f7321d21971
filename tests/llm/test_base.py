"""Messages, settings and completions: validation and round trips."""

from __future__ import annotations

import numpy as np
import pytest

from dr_core.llm import ChatMessage, Completion, GenerationSettings, LLMClient, LLMConfigError, system_user
from dr_core.llm.base import image_digest


def test_system_user_pair():
    s, u = system_user("sys text", "user text")
    assert (s.role, s.content, u.role, u.content) == ("system", "sys text", "user", "user text")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"max_new_tokens": 0}, "max_new_tokens must be >= 1"),
        ({"temperature": -0.1}, "temperature must be >= 0"),
        ({"top_p": 0}, "top_p must be in"),
    ],
)
def test_settings_validation(kwargs, message):
    with pytest.raises(LLMConfigError, match=message):
        GenerationSettings(**kwargs)


def test_settings_and_completion_round_trip():
    s = GenerationSettings(max_new_tokens=9, temperature=0.0, stop=("\n",))
    assert GenerationSettings.from_dict(s.to_dict()) == s
    valid = "valid: max_new_tokens, seed, stop, temperature, top_logprobs, top_p"
    with pytest.raises(LLMConfigError, match=valid):
        GenerationSettings.from_dict({"max_tokens": 3})
    c = Completion(text="x", model="m", backend="b", prompt_tokens=3, errors=("e",), value=(1,))
    back = Completion.from_dict(c.to_dict())
    assert back == c and back.value is None  # the parsed value is re-derived, not stored


def test_message_validation_and_image_digest():
    with pytest.raises(LLMConfigError, match="role must be one of system, user, assistant"):
        ChatMessage(role="tool", content="x")
    a = np.zeros((4, 4, 3), np.uint8)
    b = a.copy()
    b[0, 0, 0] = 1
    assert image_digest(a) != image_digest(b) and image_digest(a) == image_digest(a.copy())
    assert ChatMessage(role="user", content="x", images=(a,)).to_dict()["images"] == [image_digest(a)]


def test_clients_satisfy_the_protocol():
    from dr_core.llm import OpenAICompatClient

    assert isinstance(OpenAICompatClient(base_url="http://127.0.0.1:1/v1", model="m"), LLMClient)
