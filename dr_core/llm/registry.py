"""``make_llm``: one factory for every LLM backend, from a name, a mapping or an :class:`LLMSpec`."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from dr_core.llm.base import LLMClient
from dr_core.llm.exceptions import LLMConfigError

ISOLATIONS = ("none", "process", "auto")
BACKENDS = ("embedded", "llama-cpp", "transformers", "transformers-vlm", "openai")
ALIASES = {
    "default": "embedded",
    "smollm2": "embedded",
    "llamacpp": "llama-cpp",
    "gguf": "llama-cpp",
    "hf": "transformers",
    "local": "transformers",
    "vlm": "transformers-vlm",
    "qwen2.5-vl": "transformers-vlm",
    "vllm": "openai",
    "openai-compatible": "openai",
    "remote": "openai",
}


@dataclass(frozen=True, kw_only=True)
class LLMSpec:
    """Which LLM to use and how. Fields a backend does not use are ignored by it.

    backend: one of :data:`BACKENDS` (or an alias). model: id or local folder (transformers),
    a ``.gguf`` file (llama-cpp), served model name (openai), for the embedded model "tuned"
    (default: the shipped LoRA adapter), "untuned" or a ``dr train-embedded`` output folder /
    ``lora.npz`` (:func:`dr_core.llm.embedded.resolve_model`). runtime: the embedded model's
    runtime (auto, llama-cpp, transformers). threads / n_ctx: llama.cpp's CPU threads (default:
    decided per request by :func:`dr_core.llm.threads.decide_threads`, or ``DR_LLM_THREADS``) and
    context. record_path / record_mode: wrap the client
    in a :class:`~dr_core.llm.recording.RecordingClient`.
    """

    backend: str = "embedded"
    model: str | None = None
    base_url: str | None = None
    api_key: str | None = None
    guided: str = "auto"
    timeout_s: float = 120.0
    device: str = "auto"
    dtype: str = "auto"
    gguf_file: str | None = None
    runtime: str = "auto"
    threads: int | None = None
    n_ctx: int = 8192
    prefix_cache: bool = True
    max_attempts: int = 3
    record_path: str | None = None
    record_mode: str = "auto"
    isolation: str = "none"

    def __post_init__(self) -> None:
        object.__setattr__(self, "backend", canonical_backend(self.backend))
        if self.isolation not in ISOLATIONS:
            raise LLMConfigError(f"unknown isolation {self.isolation!r}; valid: {', '.join(ISOLATIONS)}")
        if self.backend == "embedded":
            from dr_core.llm.embedded import RUNTIMES, check_model

            check_model(self.model)  # a typo fails here, not at the first request

            runtime = str(self.runtime).strip().lower().replace("_", "-")
            if runtime not in RUNTIMES:
                raise LLMConfigError(
                    f"unknown embedded runtime {self.runtime!r}; valid: {', '.join(RUNTIMES)}"
                )
            object.__setattr__(self, "runtime", runtime)

    def native(self) -> bool:
        """Whether this backend runs native code in-process (llama.cpp), which can crash it."""
        if self.backend == "llama-cpp":
            return True
        if self.backend == "embedded":
            from dr_core.llm.embedded import resolve_runtime

            return resolve_runtime(self.runtime) == "llama-cpp"
        return False

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> LLMSpec:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise LLMConfigError(f"unknown LLM settings {sorted(unknown)}; valid: {', '.join(sorted(known))}")
        return cls(**dict(d))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def canonical_backend(name: str) -> str:
    key = str(name).strip().lower()
    key = ALIASES.get(key, key)
    if key not in BACKENDS:
        raise LLMConfigError(
            f"unknown LLM backend {name!r}; valid: {', '.join(BACKENDS)} "
            f"(aliases: {', '.join(f'{a}={b}' for a, b in sorted(ALIASES.items()))})"
        )
    return key


def _embedded(s: LLMSpec) -> LLMClient:
    from dr_core.llm.embedded import make_embedded

    return make_embedded(
        runtime=s.runtime,
        device=s.device,
        prefix_cache=s.prefix_cache,
        threads=s.threads,
        max_attempts=s.max_attempts,
        model=s.model,
    )


def _llama_cpp(s: LLMSpec) -> LLMClient:
    from dr_core.llm.llama_cpp_local import LlamaCppClient

    if not s.model:
        raise LLMConfigError(
            "backend 'llama-cpp' needs model= (a .gguf file, e.g. llama-cpp:/models/qwen2.5-7b.gguf)"
        )
    return LlamaCppClient(
        s.model, n_ctx=s.n_ctx, threads=s.threads, prefix_cache=s.prefix_cache, max_attempts=s.max_attempts
    )


def _transformers(s: LLMSpec) -> LLMClient:
    from dr_core.llm.transformers_local import TransformersClient

    if not s.model:
        raise LLMConfigError("backend 'transformers' needs model= (a local folder or a cached model id)")
    return TransformersClient(
        s.model,
        gguf_file=s.gguf_file,
        device=s.device,
        dtype=s.dtype,
        prefix_cache=s.prefix_cache,
        max_attempts=s.max_attempts,
    )


def _vlm(s: LLMSpec) -> LLMClient:
    from dr_core.llm.transformers_vlm import TransformersVLMClient

    if not s.model:
        raise LLMConfigError("backend 'transformers-vlm' needs model= (a local Qwen2.5-VL-class folder)")
    return TransformersVLMClient(s.model, device=s.device, dtype=s.dtype, max_attempts=s.max_attempts)


def _openai(s: LLMSpec) -> LLMClient:
    from dr_core.llm.openai_compat import OpenAICompatClient

    return OpenAICompatClient(
        base_url=s.base_url,
        model=s.model,
        api_key=s.api_key,
        timeout_s=s.timeout_s,
        guided=s.guided,
        max_attempts=s.max_attempts,
    )


def _worker(s: LLMSpec) -> LLMClient:
    """The client in a child process; the embedded model falls back to its transformers runtime."""
    from dr_core.llm.worker import WorkerLLM

    inner = dataclasses.replace(s, record_path=None, isolation="none")
    fallback = None
    if s.backend == "embedded" and s.native():
        import importlib.util

        if importlib.util.find_spec("transformers") is not None:
            fallback = dataclasses.replace(inner, runtime="transformers")
    return WorkerLLM(inner, build=make_llm, fallback=fallback)  # type: ignore[return-value]


_FACTORIES: dict[str, Callable[[LLMSpec], LLMClient]] = {
    "embedded": _embedded,
    "llama-cpp": _llama_cpp,
    "transformers": _transformers,
    "transformers-vlm": _vlm,
    "openai": _openai,
}


def make_llm(spec: str | Mapping[str, Any] | LLMSpec = "embedded", **overrides: Any) -> LLMClient:
    """Build an LLM client.

    ``spec`` is a backend name (``"embedded"``), ``"backend:model"`` (``"transformers:/models/qwen"``,
    ``"openai:Qwen/Qwen2.5-7B-Instruct"``), a mapping of :class:`LLMSpec` fields, or an LLMSpec;
    keyword ``overrides`` replace fields. Nothing loads until the first request.
    """
    if isinstance(spec, LLMSpec):
        s = spec
    elif isinstance(spec, Mapping):
        s = LLMSpec.from_dict(spec)
    elif isinstance(spec, str):
        backend, _, model = spec.partition(":")
        s = LLMSpec(backend=backend, model=model or None)
    else:
        raise LLMConfigError(f"make_llm takes a name, a mapping or an LLMSpec, got {type(spec).__name__}")
    if overrides:
        s = LLMSpec.from_dict({**s.to_dict(), **overrides})
    if s.isolation == "process" or (s.isolation == "auto" and s.native()):
        client = _worker(s)
    else:
        client = _FACTORIES[s.backend](s)
    if s.record_path:
        from dr_core.llm.recording import RecordingClient

        client = RecordingClient(client, s.record_path, mode=s.record_mode)  # type: ignore[assignment]
    return client
