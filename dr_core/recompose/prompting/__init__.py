"""Skill-augmented ICL: the prompt builder, the observation text and the reply parser."""

from dr_core.recompose.prompting.icl import (
    PROMPT_STYLES,
    Prompt,
    PromptError,
    PromptExample,
    PromptQuery,
    PromptSection,
    build_prompt,
    count_tokens,
)
from dr_core.recompose.prompting.observation import keyframe_observation_text, observation_text, scene_voxels
from dr_core.recompose.prompting.parser import ParseIssue, ParseResult, parse_actions

__all__ = [
    "PROMPT_STYLES",
    "ParseIssue",
    "ParseResult",
    "Prompt",
    "PromptError",
    "PromptExample",
    "PromptQuery",
    "PromptSection",
    "build_prompt",
    "count_tokens",
    "keyframe_observation_text",
    "observation_text",
    "parse_actions",
    "scene_voxels",
]
