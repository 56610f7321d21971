"""LLM clients behind one interface, constrained decoding, and record/replay.

A predictor builds its prompt as system text + user text and calls::

    llm = make_llm("embedded")                       # or "openai", "transformers:<path>"
    reply = llm.complete(system_user(system, user), GenerationSettings(),
                         ActionListConstraint(upper=codec.upper, max_actions=10))
    reply.value   # ((ix, iy, iz, iroll, ipitch, iyaw, g), ...), already range-checked

Heavy backends (torch, transformers) are imported only when their client is built.
"""

from dr_core.llm.base import (
    BaseClient,
    ChatMessage,
    Completion,
    GenerationSettings,
    LLMClient,
    request_key,
    system_user,
)
from dr_core.llm.constraints import (
    ActionListConstraint,
    GrammarConstraint,
    GrammarLogitsProcessor,
    OutputConstraint,
    SkillActionConstraint,
    SkillLabelConstraint,
    SkillPlanConstraint,
)
from dr_core.llm.embedded import EmbeddedLlamaCpp, EmbeddedLLM, make_embedded
from dr_core.llm.exceptions import (
    BackendUnavailableError,
    ConstraintFailedError,
    ConstraintViolation,
    LLMConfigError,
    LLMConnectionError,
    LLMError,
    LLMServerError,
    LLMTimeoutError,
    ReplayMissError,
)
from dr_core.llm.llama_cpp_local import LlamaCppClient
from dr_core.llm.logprobs import LogprobsClient, TokenAlternative, TokenLogprobs, action_integers
from dr_core.llm.openai_compat import OpenAICompatClient
from dr_core.llm.recording import RecordingClient, ReplyStore
from dr_core.llm.registry import BACKENDS, LLMSpec, make_llm
from dr_core.llm.transformers_local import TransformersClient
from dr_core.llm.transformers_vlm import TransformersVLMClient

__all__ = [
    "BACKENDS",
    "ActionListConstraint",
    "SkillActionConstraint",
    "BackendUnavailableError",
    "BaseClient",
    "ChatMessage",
    "Completion",
    "ConstraintFailedError",
    "ConstraintViolation",
    "EmbeddedLLM",
    "EmbeddedLlamaCpp",
    "GenerationSettings",
    "GrammarConstraint",
    "GrammarLogitsProcessor",
    "LLMClient",
    "LLMConfigError",
    "LLMConnectionError",
    "LLMError",
    "LLMServerError",
    "LLMSpec",
    "LLMTimeoutError",
    "LlamaCppClient",
    "LogprobsClient",
    "OpenAICompatClient",
    "OutputConstraint",
    "RecordingClient",
    "ReplayMissError",
    "ReplyStore",
    "SkillLabelConstraint",
    "SkillPlanConstraint",
    "TokenAlternative",
    "TokenLogprobs",
    "TransformersClient",
    "TransformersVLMClient",
    "action_integers",
    "make_embedded",
    "make_llm",
    "request_key",
    "system_user",
]
