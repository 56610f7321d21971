"""Local transformers backend: a causal LM from a model id, a local folder or a GGUF file.

Offline by construction: everything loads with ``local_files_only=True``. Loaded models are
cached per process (keyed by path, GGUF file, device and dtype), so tests and a rollout load a
model once.

Prefix reuse (issue part 9): the demo part of a prompt is the same at every step of a rollout.
The client keeps the KV cache of its previous request and, when a new prompt starts with the
same tokens, crops the cache to that common prefix and only runs the new tokens through the
model. ``Completion.cached_prefix_tokens`` says how many prompt tokens were served from it.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dr_core.llm.base import BaseClient, ChatMessage, Completion, GenerationSettings
from dr_core.llm.constraints import OutputConstraint, grammar_processor
from dr_core.llm.exceptions import BackendUnavailableError, LLMConfigError, LLMError
from dr_core.llm.logprobs import LogprobRecorder, requested

log = logging.getLogger(__name__)
_MODELS: dict[tuple[str, str | None, str, str], tuple[Any, Any]] = {}
_LOAD_LOCK = threading.Lock()


def require_transformers() -> tuple[Any, Any]:
    """Import torch and transformers, or say how to install them."""
    try:
        import torch
        import transformers
    except ImportError as e:
        raise BackendUnavailableError(
            f"the transformers backends need torch and transformers ({e}); install them with "
            "pip install 'decompose-recompose[models]'"
        ) from None
    return torch, transformers


def resolve_device(device: str) -> str:
    """'auto' -> 'cuda' when a GPU is visible, else 'cpu'."""
    torch, _ = require_transformers()
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise LLMConfigError(
            f"device {device!r} was asked for but no CUDA GPU is visible; use 'cpu' or 'auto'"
        )
    return device


def _dtype(dtype: str, device: str) -> Any:
    torch, _ = require_transformers()
    if dtype == "auto":
        return torch.bfloat16 if device.startswith("cuda") else torch.float32
    try:
        return {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}[dtype]
    except KeyError:
        raise LLMConfigError(f"dtype must be auto, float32, float16 or bfloat16, got {dtype!r}") from None


def not_found_message(model: str, what: str = "model") -> str:
    return (
        f"{what} {model!r} is not a local folder and is not in the local Hugging Face cache; this "
        "machine loads nothing from the network. Download it where there is network "
        "(huggingface-cli download ...) and pass its local folder, or use the embedded default."
    )


def converted_gguf_dir(gguf: Path) -> Path:
    """Where the transformers form of ``gguf`` is kept: the user cache, keyed by the file's
    name, size and modification time."""
    from dr_core.llm.adapters import cache_dir

    st = gguf.stat()
    return cache_dir() / "transformers" / f"{gguf.stem}-{st.st_size}-{st.st_mtime_ns}"


def from_pretrained(model: str, gguf_file: str | None, dtype: Any) -> tuple[Any, Any]:
    """A fresh (model, tokenizer) from a folder, or from a GGUF file in it.

    transformers reads a GGUF by parsing its metadata (the whole vocabulary) and dequantizing
    every tensor on each load, which costs far more than reading weights. So the first load
    also writes the result as safetensors (float32: the dequantized weights exactly) to the
    user cache, and later loads read that folder.
    """
    torch, transformers = require_transformers()
    kw: dict[str, Any] = {"local_files_only": True}
    if gguf_file is None:
        tok = transformers.AutoTokenizer.from_pretrained(model, **kw)
        return transformers.AutoModelForCausalLM.from_pretrained(model, dtype=dtype, **kw), tok
    converted = converted_gguf_dir(Path(model) / gguf_file)
    if (converted / "config.json").is_file():
        tok = transformers.AutoTokenizer.from_pretrained(str(converted), **kw)
        return transformers.AutoModelForCausalLM.from_pretrained(str(converted), dtype=dtype, **kw), tok
    tok = transformers.AutoTokenizer.from_pretrained(model, gguf_file=gguf_file, **kw)
    lm = transformers.AutoModelForCausalLM.from_pretrained(
        model, gguf_file=gguf_file, dtype=torch.float32, **kw
    )
    _save_converted(lm, tok, converted)
    return lm.to(dtype), tok


def _save_converted(lm: Any, tok: Any, dst: Path) -> None:
    """Write the converted model whole or not at all; a cache that cannot be written only
    costs the next load its conversion."""
    import shutil
    import tempfile

    try:
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{dst.name}.", dir=dst.parent))
    except OSError as e:
        log.warning("cannot keep the converted GGUF in %s (%s); the next load converts it again", dst, e)
        return
    try:
        # save_pretrained refuses a model loaded from GGUF (it counts as quantized), so the
        # parts are written one by one: weights (tied ones once), config, generation, tokenizer.
        from safetensors.torch import save_model

        save_model(lm, str(tmp / "model.safetensors"), metadata={"format": "pt"})
        config = lm.config.to_dict()
        config.pop("quantization_config", None)
        (tmp / "config.json").write_text(json.dumps(config, indent=2))
        lm.generation_config.save_pretrained(tmp)
        tok.save_pretrained(tmp)
        tmp.rename(dst)  # fails if another process got there first: its copy serves
    except OSError as e:
        if not (dst / "config.json").is_file():
            log.warning("cannot keep the converted GGUF in %s (%s); the next load converts it again", dst, e)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def load_causal_lm(model: str, *, gguf_file: str | None = None, device: str = "auto", dtype: str = "auto"):
    """(model, tokenizer) for ``model`` (a folder or a cached hub id), loaded once per process."""
    dev = resolve_device(device)
    key = (str(model), gguf_file, dev, dtype)
    with _LOAD_LOCK:
        if key in _MODELS:
            return _MODELS[key]
        if gguf_file is not None and not (Path(model) / gguf_file).is_file():
            raise BackendUnavailableError(f"GGUF file not found: {Path(model) / gguf_file}")
        try:
            lm, tok = from_pretrained(model, gguf_file, _dtype(dtype, dev))
        except OSError as e:
            raise BackendUnavailableError(f"{not_found_message(model)} ({e})") from None
        except ImportError as e:
            raise BackendUnavailableError(
                f"loading {model!r} needs a package that is missing: {e}. "
                "For GGUF files: pip install gguf accelerate"
            ) from None
        lm.to(dev).eval()
        _MODELS[key] = (lm, tok)
        return lm, tok


def render_chat(tokenizer: Any, messages: Sequence[ChatMessage]) -> str:
    """The prompt text of a conversation, through the tokenizer's chat template when it has one."""
    msgs = [{"role": m.role, "content": m.content} for m in messages]
    if getattr(tokenizer, "chat_template", None):
        return tokenizer.apply_chat_template(msgs, tokenize=False, add_generation_prompt=True)
    # A plain fallback for base models without a template.
    body = "".join(f"{m['role'].capitalize()}: {m['content']}\n" for m in msgs)
    return body + "Assistant:"


def eos_ids(model: Any, tokenizer: Any) -> list[int]:
    """Every token id that ends a reply (generation config first, then the tokenizer)."""
    ids = getattr(model.generation_config, "eos_token_id", None)
    ids = [ids] if isinstance(ids, int) else list(ids or [])
    if tokenizer.eos_token_id is not None and tokenizer.eos_token_id not in ids:
        ids.append(tokenizer.eos_token_id)
    return ids


def generation_kwargs(settings: GenerationSettings) -> dict[str, Any]:
    kw: dict[str, Any] = {"max_new_tokens": settings.max_new_tokens}
    if settings.temperature > 0:
        kw.update(do_sample=True, temperature=settings.temperature, top_p=settings.top_p, top_k=0)
    else:
        kw.update(do_sample=False, temperature=None, top_p=None, top_k=None)
    return kw


def cache_kw(model: Any) -> str:
    """The generate() keyword of the KV cache: ``cache`` in transformers >= 5.x, before that
    ``past_key_values``."""
    import inspect

    return "cache" if "cache" in inspect.signature(model.forward).parameters else "past_key_values"


def cut_at_stop(text: str, stop: Sequence[str]) -> tuple[str, bool]:
    cuts = [text.index(s) for s in stop if s and s in text]
    return (text[: min(cuts)], True) if cuts else (text, False)


class TransformersClient(BaseClient):
    """A local causal LM through transformers.

    Args:
        model: a local folder or a hub id already in the local cache.
        gguf_file: name of a GGUF file inside ``model`` (transformers de-quantises it).
        device: "auto" (GPU when visible), "cpu", "cuda", "cuda:1", ...
        dtype: "auto" (bfloat16 on GPU, float32 on CPU), "float32", "float16", "bfloat16".
        name_as: the model name used in completions and record keys (default: ``model``);
            lets a model whose folder differs between machines keep one name.
        prefix_cache: reuse the previous request's KV cache for a shared prompt prefix.
        min_prefix_tokens: shortest shared prefix worth reusing.
        max_attempts: validate-and-retry rounds for constrained requests.
    """

    name = "transformers"

    def __init__(
        self,
        model: str,
        *,
        gguf_file: str | None = None,
        device: str = "auto",
        dtype: str = "auto",
        prefix_cache: bool = True,
        min_prefix_tokens: int = 16,
        max_attempts: int = 3,
        name_as: str | None = None,
    ):
        super().__init__(max_attempts=max_attempts)
        if not model:
            raise LLMConfigError("the transformers backend needs a model id or a local folder")
        self.path = str(model)
        self.model = name_as or str(model)
        self.gguf_file = gguf_file
        self.device = device
        self.dtype = dtype
        self.prefix_cache = prefix_cache
        self.min_prefix_tokens = min_prefix_tokens
        self._cache: Any = None
        self._cache_ids: list[int] = []
        self._lock = threading.Lock()

    def load(self) -> tuple[Any, Any]:
        """Load (or fetch from the process cache) the model and tokenizer."""
        return load_causal_lm(self.path, gguf_file=self.gguf_file, device=self.device, dtype=self.dtype)

    def reset_prefix_cache(self) -> None:
        self._cache, self._cache_ids = None, []

    def count_tokens(self, text: str) -> int:
        """Tokens of ``text`` under this model's tokenizer (for prompt-size reports)."""
        _, tok = self.load()
        return len(tok(text, add_special_tokens=False)["input_ids"])

    def _generate(
        self,
        messages: list[ChatMessage],
        settings: GenerationSettings,
        constraint: OutputConstraint | None,
    ) -> Completion:
        if any(m.images for m in messages):
            raise LLMConfigError(
                f"{self.model!r} is a text model; images need a vision backend "
                "(openai with a VLM endpoint, or transformers-vlm)"
            )
        torch, transformers = require_transformers()
        lm, tok = self.load()
        t0 = time.perf_counter()
        with self._lock, torch.inference_mode():
            prompt = render_chat(tok, messages)
            ids = tok(prompt, add_special_tokens=False, return_tensors="pt")["input_ids"].to(lm.device)
            new_ids = ids[0].tolist()
            past, reused = self._take_prefix(new_ids, transformers)
            procs = transformers.LogitsProcessorList()
            eos = eos_ids(lm, tok)
            if constraint is not None:
                procs.append(  # the hand-written masks or xgrammar: DR_GRAMMAR_ENGINE
                    grammar_processor(
                        constraint, tok, eos, prompt_len=len(new_ids), max_new_tokens=settings.max_new_tokens
                    )
                )
            recorder = None
            if requested(settings):  # custom processors run before temperature / top-p: raw scores
                recorder = LogprobRecorder(
                    requested(settings), len(new_ids), procs[0] if procs else None, torch_scores=True
                )
                procs = transformers.LogitsProcessorList([recorder])
            try:
                with torch.random.fork_rng(devices=[]):
                    if settings.seed is not None:
                        torch.manual_seed(settings.seed)
                    out = lm.generate(
                        input_ids=ids,
                        attention_mask=torch.ones_like(ids),
                        **{cache_kw(lm): past},
                        logits_processor=procs,
                        eos_token_id=eos,
                        pad_token_id=tok.pad_token_id if tok.pad_token_id is not None else eos[0],
                        return_dict_in_generate=True,
                        **generation_kwargs(settings),
                        **({"stop_strings": list(settings.stop), "tokenizer": tok} if settings.stop else {}),
                    )
            except (RuntimeError, ValueError) as e:
                self.reset_prefix_cache()  # a half-updated cache must not be reused
                raise LLMError(f"{self.model}: generation failed ({type(e).__name__}: {e})") from e
            seq = out.sequences[0].tolist()
            gen = seq[len(new_ids) :]
            cache = getattr(out, "cache", None) or getattr(out, "past_key_values", None)
            if self.prefix_cache and cache is not None:
                self._cache = cache
                self._cache_ids = seq[: self._cache.get_seq_length()]
        ended = bool(gen) and gen[-1] in eos
        text = tok.decode(gen, skip_special_tokens=True)
        text, stopped = cut_at_stop(text, settings.stop)
        logprobs = None
        if recorder is not None:
            recorder.finish(gen[-1] if gen else None)
            logprobs = recorder.result(
                lambda t: tok.decode([t], skip_special_tokens=True),
                lambda ids: tok.decode(list(ids), skip_special_tokens=True),
                text,
            )
        return Completion(
            text=text,
            model=self.model,
            backend=self.name,
            prompt_tokens=len(new_ids),
            completion_tokens=len(gen),
            latency_s=time.perf_counter() - t0,
            finish_reason="stop" if ended or stopped else "length",
            cached_prefix_tokens=reused,
            guided="logits" if constraint is not None else None,
            logprobs=logprobs,
        )

    def _take_prefix(self, new_ids: list[int], transformers: Any) -> tuple[Any, int]:
        if not self.prefix_cache or self._cache is None:
            return transformers.DynamicCache(), 0
        common = 0
        for a, b in zip(self._cache_ids, new_ids, strict=False):
            if a != b:
                break
            common += 1
        common = min(common, len(new_ids) - 1)  # at least one new token must run
        if common < self.min_prefix_tokens:
            self.reset_prefix_cache()
            return transformers.DynamicCache(), 0
        extra = self._cache.get_seq_length() - common
        if extra > 0:
            self._cache.crop(-extra)  # negative = drop that many tokens (same in transformers 4 and 5)
        return self._cache, common
