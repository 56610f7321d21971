"""VLM annotator: a vision-language model proposes the skill label of each segment.

Paper sec. 3.2: the VLM receives the start and end keyframe images (o_k, o_{k+1}), the gripper
transition (g_k, g_{k+1}), the object names and the task instruction, and answers
``Verb[obj]`` / ``Verb[obj1, obj2]``. The reply is forced (local backends) or checked (remote)
against the skill-label grammar over the vocabulary and the scene's object names; then
:func:`dr_core.decompose.annotation.annotate_demo` applies the gripper constraints and post-processing.

Any :class:`~dr_core.llm.LLMClient` that accepts images works: the OpenAI-compatible client
against a vision endpoint (vLLM serving Qwen2.5-VL) or
:class:`~dr_core.llm.transformers_vlm.TransformersVLMClient`.
"""

from __future__ import annotations

from collections.abc import Mapping

from dr_core.decompose.annotation.base import SegmentQuery
from dr_core.decompose.skills import SkillLabel, Vocabulary, default_vocabulary
from dr_core.exceptions import DRError
from dr_core.llm import (
    ChatMessage,
    ConstraintFailedError,
    ConstraintViolation,
    GenerationSettings,
    LLMClient,
    SkillLabelConstraint,
)

PREFERRED_CAMERAS = ("front", "overhead", "left_shoulder", "right_shoulder", "wrist")


class VLMAnnotationError(DRError):
    """A segment could not be labelled (no image to show, or no valid label came back)."""


def _transition_text(start_open: bool, end_open: bool, vocab: Vocabulary) -> str:
    s, e = ("open" if start_open else "closed"), ("open" if end_open else "closed")
    if start_open and not end_open:
        return f"{s} -> {e} (the gripper closes: the label must be {vocab.grasp_verb}[object])"
    if not start_open and end_open:
        return f"{s} -> {e} (the gripper opens: the label must be {vocab.release_verb}[object])"
    return f"{s} -> {e} (no gripper change: not {vocab.grasp_verb} or {vocab.release_verb})"


class VLMAnnotator:
    """Implements :class:`dr_core.decompose.annotation.base.Annotator` with a vision-language model.

    Args:
        llm: a client that accepts ``ChatMessage.images``.
        camera: which camera's images to show; default: the first of front, overhead,
            left_shoulder, right_shoulder, wrist that the keyframes have.
        settings: decoding settings (default: greedy, 32 new tokens: a label is short).
    """

    def __init__(
        self,
        llm: LLMClient,
        *,
        camera: str | None = None,
        vocabulary: Vocabulary | None = None,
        settings: GenerationSettings | None = None,
        name: str | None = None,
    ):
        self.llm = llm
        self.camera = camera
        self.vocabulary = vocabulary or default_vocabulary()
        self.settings = settings or GenerationSettings(max_new_tokens=32, temperature=0.0)
        self.name = name or f"vlm:{llm.model}"

    def system_prompt(self) -> str:
        verbs = "\n".join(f"- {v.arity_text}: {v.description}" for v in self.vocabulary)
        return (
            "You label segments of robot manipulation demonstrations with one atomic skill.\n"
            "You see two images: the first is the start of the segment, the second its end.\n"
            "Answer with exactly one label Verb[object] or Verb[object1, object2], using only "
            f"these verbs:\n{verbs}\n"
            "and only the object names given. A two-object label is Verb[moved_object, target]. "
            "Reply with the label alone."
        )

    def pick_camera(self, images: Mapping[str, object]) -> str:
        if self.camera is not None:
            if self.camera not in images:
                raise VLMAnnotationError(
                    f"camera {self.camera!r} has no image here; "
                    f"cameras: {', '.join(sorted(images)) or '(none)'}"
                )
            return self.camera
        for cam in PREFERRED_CAMERAS:
            if cam in images:
                return cam
        if not images:
            raise VLMAnnotationError("the keyframes carry no images; the VLM annotator needs o_k and o_{k+1}")
        return sorted(images)[0]

    def build_messages(self, query: SegmentQuery) -> list[ChatMessage]:
        """System text plus one user turn holding the two keyframe images and the text."""
        cam = self.pick_camera(query.start.images)
        if cam not in query.end.images:
            raise VLMAnnotationError(f"the end keyframe of segment {query.segment + 1} has no {cam!r} image")
        movable = f"\nMovable objects: {', '.join(query.movable_objects)}" if query.movable_objects else ""
        text = (
            f"Task instruction: {query.instruction}\n"
            f"Objects in the scene: {', '.join(query.object_names)}{movable}\n"
            f"Segment {query.segment + 1}: image 1 is its start keyframe, image 2 its end keyframe "
            f"({cam} camera).\n"
            f"Gripper: {_transition_text(*query.gripper_transition, self.vocabulary)}\n"
            "Label:"
        )
        return [
            ChatMessage(role="system", content=self.system_prompt()),
            ChatMessage(role="user", content=text, images=(query.start.images[cam], query.end.images[cam])),
        ]

    def label_segment(self, query: SegmentQuery) -> SkillLabel:
        """The VLM's label of one segment (before the core's constraints)."""
        if not query.object_names:
            raise VLMAnnotationError(
                f"segment {query.segment + 1} of {query.demo_id!r}: no object names to label with"
            )
        constraint = SkillLabelConstraint(objects=query.object_names, vocabulary=self.vocabulary)
        try:
            c = self.llm.complete(self.build_messages(query), self.settings, constraint)
        except ConstraintFailedError as e:
            raise VLMAnnotationError(f"{query.demo_id!r} segment {query.segment + 1}: {e}") from None
        if c.value is not None:
            return c.value
        try:
            return constraint.validate(c.text)  # a client that does not check replies itself
        except ConstraintViolation as e:
            raise VLMAnnotationError(f"{query.demo_id!r} segment {query.segment + 1}: {e}") from None


VLM_BACKENDS = ("transformers-vlm", "openai")


def make_vlm(spec: str, base_url: str | None = None, *, device: str = "auto") -> LLMClient:
    """The labelling VLM of ``--vlm SPEC``: ``transformers-vlm:<local Qwen2.5-VL folder>``, or
    ``openai:<served model>`` with ``base_url`` (vLLM serving Qwen2.5-VL). Nothing loads until
    the first segment."""
    from dr_core.llm import make_llm
    from dr_core.llm.exceptions import LLMConfigError
    from dr_core.llm.registry import canonical_backend

    backend, _, model = spec.strip().partition(":")
    try:
        backend = canonical_backend(backend)
    except LLMConfigError:
        backend = ""
    if backend not in VLM_BACKENDS or not model:
        raise VLMAnnotationError(
            f"--vlm {spec!r}: give transformers-vlm:<local Qwen2.5-VL folder> or openai:<model> "
            "(with --vlm-base-url)"
        )
    if backend == "openai":
        if not base_url:
            raise VLMAnnotationError(f"--vlm {spec!r} needs --vlm-base-url (e.g. http://127.0.0.1:8000/v1)")
        return make_llm({"backend": backend, "model": model, "base_url": base_url})
    return make_llm({"backend": backend, "model": model, "device": device})
