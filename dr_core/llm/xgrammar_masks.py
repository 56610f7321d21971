"""Local constrained decoding with xgrammar (the structured-generation engine of vLLM and
SGLang) on the constraint's own GBNF: the same grammar as every other form.

Drop-in alternatives to the hand-written token masks of :mod:`dr_core.llm.constraints`, with the
same constructor: :class:`XGrammarLogitsProcessor` for transformers (torch scores, CPU kernel)
and :class:`XGrammarNumpyProcessor` for llama-cpp-python (one numpy row). Pick one with
:func:`dr_core.llm.constraints.grammar_processor`.

One difference: xgrammar does not know the token budget, so near ``max_new_tokens`` it does not
steer the model to close the list as the hand-written masks do; a reply can then be cut off
(the validate-and-retry loop reports and retries it).

The vocabulary comes from :class:`~dr_core.llm.token_vocab.TokenVocab` (the same token texts the
hand-written masks use; special tokens and partial UTF-8 pieces are left empty, which xgrammar
treats as never allowed), so it works for Hugging Face tokenizers and GGUF vocabularies alike.
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Sequence
from typing import Any

import numpy as np

from dr_core.llm.exceptions import BackendUnavailableError, LLMConfigError

INSTALL_HINT = "pip install --no-deps xgrammar apache-tvm-ffi (its triton dependency is for GPUs only)"

_LOCK = threading.Lock()
# One compiler per (token index, vocabulary size, stop tokens); the compiler caches grammars.
_COMPILERS: weakref.WeakKeyDictionary[Any, dict[tuple[int, tuple[int, ...]], Any]] = (
    weakref.WeakKeyDictionary()
)


def require_xgrammar() -> Any:
    try:
        import xgrammar
    except ImportError as e:
        raise BackendUnavailableError(
            f"the xgrammar grammar engine is not installed ({e}); {INSTALL_HINT}"
        ) from None
    return xgrammar


def available() -> bool:
    try:
        require_xgrammar()
    except BackendUnavailableError:
        return False
    return True


def _compiler(index: Any, vocab_size: int, eos: tuple[int, ...]) -> Any:
    xgr = require_xgrammar()
    with _LOCK:
        per_index = _COMPILERS.setdefault(index, {})
        comp = per_index.get((vocab_size, eos))
        if comp is None:
            vocab = [index.texts.get(i, "") for i in range(vocab_size)]
            info = xgr.TokenizerInfo(
                vocab, xgr.VocabType.RAW, vocab_size=vocab_size, stop_token_ids=list(eos)
            )
            comp = per_index[(vocab_size, eos)] = xgr.GrammarCompiler(info, max_threads=1)
        return comp


class _XGrammarMasks:
    """A matcher per batch row, fed the tokens generated since the last call."""

    def __init__(
        self,
        constraint: Any,
        tokenizer: Any,
        eos_token_ids: Sequence[int],
        prompt_len: int,
        max_new_tokens: int | None = None,
        vocab_size: int | None = None,
    ):
        from dr_core.llm.token_vocab import token_vocab

        self.xgr = require_xgrammar()
        self.eos = tuple(int(e) for e in eos_token_ids)
        if not self.eos:
            raise LLMConfigError("constrained decoding needs the model's end-of-sequence token id")
        gbnf = getattr(constraint, "gbnf", None)
        if gbnf is None:
            raise LLMConfigError(f"xgrammar needs a constraint with a GBNF grammar; {constraint!r} has none")
        self.index = token_vocab(tokenizer)
        # Every id the tokenizer knows (special ones included), or the model's logits width.
        n = max(len(tokenizer.get_vocab()), max(self.index.texts, default=0) + 1, max(self.eos) + 1)
        self.vocab_size = int(vocab_size) if vocab_size else n
        self.compiled = _compiler(self.index, self.vocab_size, self.eos).compile_grammar(gbnf)
        self.prompt_len = prompt_len
        self.max_new_tokens = max_new_tokens
        self._rows: dict[int, tuple[Any, int]] = {}  # row -> (matcher, tokens consumed)
        self.bitmask = np.zeros((1, (self.vocab_size + 31) // 32), dtype=np.int32)

    def _matcher(self, row: int, generated: Sequence[int]) -> Any:
        m, done = self._rows.get(row, (None, 0))
        if m is None:
            m = self.xgr.GrammarMatcher(self.compiled)
        for tid in generated[done:]:
            if int(tid) in self.eos or m.is_terminated():
                break
            if not m.accept_token(int(tid)):  # cannot happen under the mask; end the reply
                break
        self._rows[row] = (m, len(generated))
        return m

    def allowed(self, row: int, generated: Sequence[int]) -> np.ndarray:
        """Boolean mask over the vocabulary of the tokens allowed next."""
        m = self._matcher(row, generated)
        if m.is_terminated():
            ok = np.zeros(self.vocab_size, dtype=bool)
            ok[list(self.eos)] = True
            return ok
        m.fill_next_token_bitmask(self.bitmask)
        return np.unpackbits(self.bitmask.view(np.uint8), bitorder="little")[: self.vocab_size].astype(bool)


class XGrammarNumpyProcessor(_XGrammarMasks):
    """For llama-cpp-python: one row of numpy logits, ``input_ids`` being prompt + reply so far."""

    def __call__(self, input_ids: Any, scores: Any) -> Any:
        ok = self.allowed(0, [int(t) for t in input_ids[self.prompt_len :]])
        if len(ok) == scores.shape[-1]:
            return np.where(ok, scores, -np.inf)
        out = np.full_like(scores, -np.inf)
        n = min(len(ok), scores.shape[-1])
        out[:n] = np.where(ok[:n], scores[:n], -np.inf)
        return out


class XGrammarLogitsProcessor(_XGrammarMasks):
    """A transformers ``LogitsProcessor``: xgrammar's bitmask applied in place by its CPU kernel."""

    def __call__(self, input_ids: Any, scores: Any) -> Any:
        import torch

        bitmask = torch.from_numpy(self.bitmask)
        for row in range(input_ids.shape[0]):
            m = self._matcher(row, input_ids[row, self.prompt_len :].tolist())
            if m.is_terminated():
                keep = scores[row, list(self.eos)].clone()
                scores[row] = float("-inf")
                scores[row, list(self.eos)] = keep
                continue
            m.fill_next_token_bitmask(self.bitmask)  # bitmask shares this buffer
            self.xgr.apply_token_bitmask_inplace(
                scores[row : row + 1], bitmask.to(scores.device), vocab_size=self.vocab_size
            )
            scores[row, self.vocab_size :] = float("-inf")  # padding columns of the model's head
        return scores
