"""llama.cpp backend: any GGUF chat model through llama-cpp-python, on CPU, offline.

On a 2-core CPU it decodes the embedded SmolLM2 several times faster than transformers
(``benchmarks/bench_llm.py``), and it runs a user's own quantised 7B GGUF on a laptop.

- The reply grammar is enforced with the same token masks as the transformers backend
  (:class:`~dr_core.llm.constraints.NumpyGrammarProcessor`, budget-aware, one mask per automaton
  state); on SmolLM2 that decodes ~20% faster than llama.cpp's own GBNF sampler, which checks
  every vocabulary entry at every step.
- Prefix reuse: llama.cpp keeps the KV cache of the last request and re-evaluates only the new
  tail of a prompt. On top of that, :class:`PrefixStateCache` keeps a few saved states, so a
  prompt that shares its start with any recent one (the same demos under another query, the
  same prompt under another sampling seed) skips the shared part.
- Greedy constrained replies are decoded several tokens per forward pass: the tokens the grammar
  forces and prompt-lookup drafts the model confirms (:mod:`dr_core.llm.llama_greedy`;
  ``benchmarks/bench_icl_decision.py`` measures the gain).
- Loaded models are cached per process, keyed by file and context size.
- Threads: OpenMP threads that sleep instead of spinning while they wait, and a thread count
  decided per request (:mod:`dr_core.llm.threads`): on a busy machine, threads spinning on all
  cores fight the other processes for them.
- :func:`requantize` re-encodes a GGUF once (e.g. Q4_1 -> Q8_0): llama.cpp has fast repacked CPU
  kernels for Q8_0/Q4_0 but not Q4_1, and Q8_0 holds every Q4_1 value almost exactly.
"""

from __future__ import annotations

import atexit
import logging
import os
import sys
import threading
import time
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dr_core.llm.base import BaseClient, ChatMessage, Completion, GenerationSettings
from dr_core.llm.constraints import NumpyGrammarProcessor, OutputConstraint, grammar_processor
from dr_core.llm.exceptions import BackendUnavailableError, LLMConfigError, LLMError
from dr_core.llm.llama_greedy import greedy_decode
from dr_core.llm.logprobs import LogprobRecorder, requested
from dr_core.llm.threads import (
    OPENMP_ENV,
    THREADS_ENV,
    CoreLoad,
    ThreadChoice,
    apply_openmp_env,
    available_cores,
    decide_threads,
    thread_mode,
)

__all__ = ["THREADS_ENV", "available_cores"]  # re-exported: the evaluation pool splits cores with them

INSTALL_HINT = "pip install llama-cpp-python (it compiles llama.cpp: a C++ compiler and ~5 minutes)"
# "0" decodes greedy constrained replies a token at a time (llama-cpp-python's loop), e.g. to
# time the batched decoder against it (benchmarks/bench_icl_decision.py --decoder token).
FAST_GREEDY_ENV = "DR_FAST_GREEDY"

_LOAD_LOCK = threading.Lock()
log = logging.getLogger(__name__)


@dataclass
class LoadedModel:
    """A loaded GGUF and what every client of it shares: the tokenizer's texts for the grammar
    masks, the chat template, and one lock (the model has one context: a request at a time)."""

    llm: Any
    vocab: GGUFVocab
    formatter: Any  # None: the GGUF has no chat template
    lock: threading.Lock = field(default_factory=threading.Lock)


_MODELS: dict[tuple[str, int], LoadedModel] = {}


def llama_cpp_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("llama_cpp") is not None


def require_llama_cpp() -> Any:
    apply_openmp_env()  # before libgomp loads with llama_cpp: it reads the wait policy once
    try:
        import llama_cpp
    except ImportError as e:
        raise BackendUnavailableError(
            f"the llama.cpp backend needs llama-cpp-python ({e}); {INSTALL_HINT}"
        ) from None
    return llama_cpp


def fast_greedy_default() -> bool:
    """``DR_FAST_GREEDY`` as a bool (unset: True)."""
    raw = os.environ.get(FAST_GREEDY_ENV, "").strip()
    if raw not in ("", "0", "1"):
        raise LLMConfigError(f"{FAST_GREEDY_ENV} must be 1 or 0, got {raw!r}")
    return raw != "0"


def _close_models() -> None:
    # Free the models while llama_cpp's module is still whole: left to interpreter teardown,
    # its destructors call already-cleared globals and print a TypeError at exit.
    while _MODELS:
        _, loaded = _MODELS.popitem()
        loaded.llm.close()


def load_gguf(path: str, *, n_ctx: int, threads: int | None = None) -> LoadedModel:
    """The ``llama_cpp.Llama`` of ``path`` with its shared parts, loaded once per process.

    ``threads`` is only the count it starts with: each request sets its own (:func:`set_threads`).
    """
    llama_cpp = require_llama_cpp()
    key = (str(path), n_ctx)
    threads = threads or available_cores()
    with _LOAD_LOCK:
        if not _MODELS:
            atexit.register(_close_models)
        if key not in _MODELS:
            if not Path(path).is_file():
                raise BackendUnavailableError(f"GGUF file not found: {path}")
            try:
                llm = llama_cpp.Llama(
                    model_path=str(path),
                    n_ctx=n_ctx,
                    n_threads=threads,
                    n_threads_batch=threads,
                    flash_attn=True,  # ~20% faster prompt evaluation on CPU, same results
                    # A saved state copies the logits buffer (n_batch x vocab floats): 128 keeps a
                    # state of SmolLM2 near 50 MB instead of 150, at the same CPU speed.
                    n_batch=128,
                    verbose=False,
                )
            except (ValueError, RuntimeError) as e:
                raise BackendUnavailableError(f"llama.cpp could not load {path}: {e}") from None
            _MODELS[key] = LoadedModel(llm=llm, vocab=GGUFVocab(llm), formatter=_chat_formatter(llm))
        return _MODELS[key]


QUANT_TYPES = ("q8_0", "q4_0", "f16")


def requantize(src: str | Path, dst: str | Path, kind: str = "q8_0") -> Path:
    """Write ``src`` re-encoded as ``kind`` to ``dst`` (once: an existing ``dst`` is kept).

    The file appears whole or not at all (written next to ``dst``, then renamed), so two
    processes starting at once never load half a file.
    """
    import ctypes

    llama_cpp = require_llama_cpp()
    dst = Path(dst)
    if dst.is_file():
        return dst
    if kind not in QUANT_TYPES:
        raise LLMConfigError(f"unknown GGUF type {kind!r}; valid: {', '.join(QUANT_TYPES)}")
    ftype = getattr(llama_cpp, f"LLAMA_FTYPE_MOSTLY_{kind.upper()}")
    params = llama_cpp.llama_model_quantize_default_params()
    params.ftype = ftype
    params.allow_requantize = True
    params.nthread = decide_threads().threads
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f"{dst.name}.{os.getpid()}.partial")
    with _quiet_native_output():  # llama.cpp prints a line per tensor
        rc = llama_cpp.llama_model_quantize(str(src).encode(), str(tmp).encode(), ctypes.byref(params))
    if rc != 0 or not tmp.is_file():
        tmp.unlink(missing_ok=True)
        raise BackendUnavailableError(f"llama.cpp could not re-encode {src} as {kind} (code {rc})")
    tmp.replace(dst)
    return dst


@contextmanager
def _quiet_native_output() -> Iterator[None]:
    """Send the C library's stdout/stderr to /dev/null for a moment (Python's own streams too)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


def set_threads(llm: Any, threads: int) -> None:
    """Compute the next passes of ``llm`` (prompt and decode) with ``threads`` threads."""
    llama_cpp = require_llama_cpp()
    if llama_cpp.llama_n_threads(llm.ctx) != threads or llama_cpp.llama_n_threads_batch(llm.ctx) != threads:
        llama_cpp.llama_set_n_threads(llm.ctx, threads, threads)
    llm.n_threads = llm.n_threads_batch = threads  # what the Llama object reports


def common_prefix(a: Sequence[int], b: Sequence[int]) -> int:
    n = 0
    for x, y in zip(a, b, strict=False):
        if x != y:
            break
        n += 1
    return n


class PrefixStateCache:
    """A few saved llama.cpp states (KV cache and tokens), least recently used evicted first.

    ``best(tokens)`` returns the state sharing the longest prefix with ``tokens``. A state of
    SmolLM2 over a 2k-token prompt is ~70 MB (its KV cache and llama-cpp-python's logits
    buffer), hence the byte budget.
    """

    def __init__(self, capacity_bytes: int):
        self.capacity_bytes = capacity_bytes
        self.nbytes = 0
        self._states: OrderedDict[tuple[int, ...], Any] = OrderedDict()

    def __len__(self) -> int:
        return len(self._states)

    def best(self, tokens: Sequence[int]) -> tuple[Any, int]:
        best_key, best_n = None, 0
        for key in self._states:
            n = common_prefix(key, tokens)
            if n > best_n:
                best_key, best_n = key, n
        if best_key is None:
            return None, 0
        self._states.move_to_end(best_key)
        return self._states[best_key], best_n

    def put(self, tokens: Sequence[int], state: Any) -> None:
        key = tuple(tokens)
        old = self._states.pop(key, None)
        if old is not None:
            self.nbytes -= _state_bytes(old)
        self._states[key] = state
        self.nbytes += _state_bytes(state)
        while len(self._states) > 1 and self.nbytes > self.capacity_bytes:
            _, evicted = self._states.popitem(last=False)
            self.nbytes -= _state_bytes(evicted)


def _state_bytes(state: Any) -> int:
    return int(getattr(state, "llama_state_size", 0)) + int(
        getattr(getattr(state, "scores", None), "nbytes", 0)
    )


class LlamaCppClient(BaseClient):
    """A GGUF chat model through llama.cpp.

    Args:
        model: path of a ``.gguf`` file.
        n_ctx: context window in tokens (prompt + reply).
        threads: CPU threads (default: ``DR_LLM_THREADS``, else decided per request by
            :func:`~dr_core.llm.threads.decide_threads`).
        prefix_cache: reuse saved states for shared prompt prefixes.
        state_cache_mb: memory for saved states (0 keeps only llama.cpp's own last request).
        name_as: the model name in completions and record keys (default: the file path).
        max_attempts: validate-and-retry rounds for constrained requests.
        fast_greedy: decode greedy constrained replies several tokens per forward pass
            (:mod:`dr_core.llm.llama_greedy`); False: llama-cpp-python's token-at-a-time loop;
            None: ``DR_FAST_GREEDY`` (1 or 0), else True.
    """

    name = "llama-cpp"

    def __init__(
        self,
        model: str,
        *,
        n_ctx: int = 8192,
        threads: int | None = None,
        prefix_cache: bool = True,
        state_cache_mb: int = 2048,
        name_as: str | None = None,
        max_attempts: int = 3,
        fast_greedy: bool | None = None,
    ):
        super().__init__(max_attempts=max_attempts)
        if not model:
            raise LLMConfigError("the llama.cpp backend needs model= (a .gguf file path)")
        if n_ctx < 256:
            raise LLMConfigError(f"n_ctx must be >= 256, got {n_ctx}")
        if threads is not None and threads < 1:
            raise LLMConfigError(f"threads must be >= 1, got {threads}")
        if threads is None:
            thread_mode()  # a bad DR_LLM_THREADS fails now, not on the first request
        if not Path(model).is_file():  # checked now, so a settings form reports it, not a rollout
            raise BackendUnavailableError(
                f"GGUF file not found: {model}; give the path of a local .gguf file"
            )
        self.path = str(model)
        self.model = name_as or str(model)
        self.n_ctx = n_ctx
        self.threads = threads
        self.prefix_cache = prefix_cache
        self.states = PrefixStateCache(state_cache_mb << 20) if prefix_cache and state_cache_mb > 0 else None
        self.fast_greedy = fast_greedy_default() if fast_greedy is None else bool(fast_greedy)
        self.last_decode = None  # the fast loop's pass counts of the latest reply, for benchmarks
        self.core_load: CoreLoad | None = None  # None: the process's shared load monitor
        self.thread_choice: ThreadChoice | None = None  # the latest request's
        self._file: str | None = None

    def model_file(self) -> str:
        """The GGUF file to load (a subclass may derive it from ``path`` on first use)."""
        return self.path

    def loaded(self) -> LoadedModel:
        """The loaded model (the file is resolved once per client, the model once per process)."""
        if self._file is None:
            self._file = self.model_file()
        return load_gguf(self._file, n_ctx=self.n_ctx, threads=self.threads)

    def load(self) -> Any:
        return self.loaded().llm

    def apply_threads(self) -> ThreadChoice:
        """Decide the thread count for the next request and set it on the model's context (call
        it holding the model's lock: its clients share the context)."""
        choice = decide_threads(self.threads, self.core_load)
        set_threads(self.loaded().llm, choice.threads)
        if self.thread_choice is None or choice.threads != self.thread_choice.threads:
            log.info("%s: llama.cpp computes with %s", self.model, choice.describe())
        self.thread_choice = choice
        return choice

    def runtime_info(self) -> dict[str, Any]:
        """How the model runs here: the latest thread choice and OpenMP's wait settings."""
        return {
            "backend": self.name,
            "model": self.model,
            "threads": self.thread_choice.to_dict() if self.thread_choice is not None else None,
            "openmp": {k: os.environ.get(k) for k in OPENMP_ENV},
        }

    def count_tokens(self, text: str) -> int:
        """Tokens of ``text`` under this model's tokenizer (for prompt-size reports)."""
        return len(self.load().tokenize(text.encode("utf-8"), add_bos=False, special=True))

    def prompt_tokens(self, messages: Sequence[ChatMessage]) -> list[int]:
        """The prompt token ids of a conversation, through the model's chat template."""
        m = self.loaded()
        if m.formatter is None:  # no template in the GGUF: a plain transcript
            body = "".join(f"{x.role.capitalize()}: {x.content}\n" for x in messages) + "Assistant:"
            return m.llm.tokenize(body.encode("utf-8"), add_bos=True, special=True)
        r = m.formatter(messages=[{"role": x.role, "content": x.content} for x in messages])
        return m.llm.tokenize(r.prompt.encode("utf-8"), add_bos=not r.added_special, special=True)

    def _generate(
        self,
        messages: list[ChatMessage],
        settings: GenerationSettings,
        constraint: OutputConstraint | None,
    ) -> Completion:
        if any(m.images for m in messages):
            raise LLMConfigError(f"{self.model!r} is a text model; images need a vision backend")
        loaded = self.loaded()
        llm = loaded.llm
        t0 = time.perf_counter()
        # Clients of one loaded model (the same file and settings) share its context: one at a time.
        with loaded.lock:
            self.apply_threads()
            tokens = self.prompt_tokens(messages)
            if len(tokens) + settings.max_new_tokens > self.n_ctx:
                raise LLMError(
                    f"{self.model}: the prompt has {len(tokens)} tokens and the reply may take "
                    f"{settings.max_new_tokens}, more than the context of {self.n_ctx}; use fewer demos "
                    "or a larger n_ctx"
                )
            reused = self._restore_prefix(llm, tokens)
            proc = None
            if constraint is not None:
                proc = grammar_processor(  # the masks, or xgrammar with DR_GRAMMAR_ENGINE
                    constraint,
                    loaded.vocab,
                    [llm.token_eos()],
                    prompt_len=len(tokens),
                    max_new_tokens=settings.max_new_tokens,
                    scores="numpy",
                )
            recorder = None
            if requested(settings):  # read the raw scores before the mask (llama.cpp's own
                # logprobs need logits_all=True: a logits buffer of n_ctx x vocab floats)
                proc = recorder = LogprobRecorder(requested(settings), len(tokens), proc)
            grammar = recorder.inner if recorder is not None else proc
            try:
                if (
                    self.fast_greedy
                    and isinstance(grammar, NumpyGrammarProcessor)
                    and settings.temperature == 0
                ):
                    out = self._greedy(llm, tokens, reused, grammar, settings, recorder)
                else:
                    out = self._sampled(llm, tokens, proc, settings)
            finally:
                self._decoded(-1, settings.max_new_tokens)
            if self.states is not None and reused < len(tokens) - 1:
                self.states.put(llm.input_ids[: llm.n_tokens].tolist(), llm.save_state())
            logprobs = None
            if recorder is not None:
                first = out["choices"][0]
                logprobs = _llama_logprobs(llm, recorder, first["text"], first.get("finish_reason"))
        choice = out["choices"][0]
        usage = out.get("usage", {})
        return Completion(
            text=choice["text"],
            model=self.model,
            backend=self.name,
            prompt_tokens=usage.get("prompt_tokens", len(tokens)),
            completion_tokens=usage.get("completion_tokens"),
            latency_s=time.perf_counter() - t0,
            finish_reason=choice.get("finish_reason"),
            cached_prefix_tokens=reused,
            prefill_s=out.get("prefill_s"),
            guided="logits" if constraint is not None else None,
            logprobs=logprobs,
        )

    def _sampled(self, llm: Any, tokens: list[int], proc: Any, settings: GenerationSettings) -> dict:
        """llama-cpp-python's own loop: sampling, logprobs, and unconstrained replies."""
        llama_cpp = require_llama_cpp()
        limit, prompt_len = settings.max_new_tokens, len(tokens)

        t0 = time.perf_counter()
        prefilled: list[float] = []

        def count(input_ids: Any, scores: Any) -> Any:
            # Called once before each new token is chosen: the reply so far is past the prompt.
            if not prefilled:  # the first call comes once the prompt is evaluated
                prefilled.append(time.perf_counter() - t0)
            self._decoded(len(input_ids) - prompt_len, limit)
            return scores

        procs = llama_cpp.LogitsProcessorList([count, *([proc] if proc is not None else [])])
        try:
            out = llm.create_completion(
                tokens,
                max_tokens=settings.max_new_tokens,
                temperature=settings.temperature,  # 0 = greedy
                top_p=settings.top_p,
                top_k=0,  # no top-k / min-p cut: the same sampling as the transformers backend
                min_p=0.0,
                repeat_penalty=1.0,
                seed=settings.seed,
                stop=list(settings.stop),
                logits_processor=procs,
            )
        except (RuntimeError, ValueError) as e:
            llm.reset()  # a half-evaluated context must not be reused
            raise LLMError(f"{self.model}: generation failed ({type(e).__name__}: {e})") from e
        out["prefill_s"] = prefilled[0] if prefilled else None
        return out

    def _greedy(
        self,
        llm: Any,
        tokens: list[int],
        cached: int,
        proc: Any,
        settings: GenerationSettings,
        recorder: LogprobRecorder | None = None,
    ) -> dict:
        """Greedy constrained decoding, several tokens per pass (:mod:`dr_core.llm.llama_greedy`),
        in the shape of a ``create_completion`` result; ``recorder`` gets each token's logits."""

        def text_of(ids: Sequence[int]) -> str:
            return llm.detokenize(list(ids)).decode("utf-8", "replace")

        def stopped(ids: list[int]) -> bool:
            self._decoded(len(ids), settings.max_new_tokens)  # called as the reply grows
            if not settings.stop:
                return False
            text = text_of(ids)
            return any(s in text for s in settings.stop)

        try:
            r = greedy_decode(
                llm,
                tokens,
                proc,
                cached=cached,
                max_new_tokens=settings.max_new_tokens,
                tokenize=lambda t: llm.tokenize(t.encode("utf-8"), add_bos=False, special=False),
                stop_check=stopped,
                record=recorder,
            )
        except (RuntimeError, ValueError) as e:
            llm.reset()
            raise LLMError(f"{self.model}: generation failed ({type(e).__name__}: {e})") from e
        text = text_of(r.tokens)
        for s in settings.stop:  # llama-cpp-python leaves the stop string out of the text
            if s in text:
                text = text[: text.index(s)]
        self.last_decode = r
        return {
            "choices": [{"text": text, "finish_reason": r.finish_reason}],
            "usage": {"prompt_tokens": len(tokens), "completion_tokens": len(r.tokens)},
            "prefill_s": r.prefill_s,
        }

    def _restore_prefix(self, llm: Any, tokens: list[int]) -> int:
        """Load the saved state that shares most of ``tokens``; return the shared length."""
        live = common_prefix(llm.input_ids[: llm.n_tokens].tolist(), tokens) if self.prefix_cache else 0
        if not self.prefix_cache:
            llm.reset()
        if self.states is None:
            return live
        state, saved = self.states.best(tokens)
        if state is not None and saved > live:
            llm.load_state(state)
            return saved
        return live


def _llama_logprobs(llm: Any, rec: LogprobRecorder, text: str, finish: str | None) -> tuple:
    """The recorder's steps as TokenLogprobs. llama.cpp never evaluates the last token it
    draws, so that one is found from the reply text: the end token when nothing is left over,
    else the top alternative (or the single token) that spells the rest."""

    def piece(tid: int) -> str:
        return llm.detokenize([tid]).decode("utf-8", "replace") if tid != llm.token_eos() else ""

    def prefix(ids: Sequence[int]) -> str:
        return llm.detokenize(list(ids)).decode("utf-8", "replace") if ids else ""

    if rec.steps:
        rest = text[len(prefix([t for t, _ in rec.chosen])) :]
        last = None
        if not rest and finish == "stop":
            last = llm.token_eos()
        elif rest:
            top = [int(t) for t in rec.steps[-1][0]]
            last = next((t for t in top if piece(t) == rest), None)
            if last is None:
                ids = llm.tokenize(rest.encode("utf-8"), add_bos=False, special=False)
                last = ids[0] if len(ids) == 1 else None
        rec.finish(last)
    return rec.result(piece, prefix, text)


class GGUFVocab:
    """What :class:`~dr_core.llm.token_vocab.TokenVocab` reads from a tokenizer, from a loaded
    llama.cpp model: each token's text (control tokens and partial UTF-8 pieces come out empty
    and are left out)."""

    def __init__(self, llm: Any):
        self._llm = llm
        self.all_special_ids = [t for t in (llm.token_eos(), llm.token_bos()) if t >= 0]

    def get_vocab(self) -> dict[str, int]:
        return {f"<{i}>": i for i in range(self._llm.n_vocab())}  # keys unused: decode() gives text

    def decode(self, ids: Sequence[int]) -> str:
        try:
            return self._llm.detokenize(list(ids)).decode("utf-8")
        except UnicodeDecodeError:
            return ""


def _chat_formatter(llm: Any) -> Any:
    template = llm.metadata.get("tokenizer.chat_template")
    if not template:
        return None
    from llama_cpp.llama_chat_format import Jinja2ChatFormatter

    def text(token_id: int) -> str:
        return llm.detokenize([token_id], special=True).decode("utf-8", "replace") if token_id >= 0 else ""

    return Jinja2ChatFormatter(
        template=template, eos_token=text(llm.token_eos()), bos_token=text(llm.token_bos())
    )
