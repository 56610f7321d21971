"""Greedy constrained decoding on llama.cpp with several tokens per forward pass.

On 2 CPU cores one forward pass of SmolLM2-135M costs ~20 ms for one token and ~70 ms for
eight, so a reply decoded a token at a time pays mostly for passes, not tokens. Two kinds of
token ride along with the token just chosen, in the same pass:

- **Forced tokens (jump-forward).** Where the grammar leaves one way to go (a skill label the
  plan spells out, ``]:`` after it), those characters are tokenized and evaluated without
  asking the model. The last token of such a run is left to the model, which may merge it with
  the free characters after it, as it would have decoding a token at a time.
- **Prompt-lookup drafts.** A reply copies much of its prompt (a demo's numbers for the same
  skill), so the tokens that followed the reply's last few tokens where they occur in the prompt
  are proposed, with logits for every one. Each is kept only while it is the model's own masked
  argmax; the first one that is not is replaced by that argmax, as greedy decoding would have.

So a reply is the greedy reply, up to the float rounding of a batched pass against a
one-token one (which can flip a near-tie). Logprob requests (the dashboard's heat strip) are
decoded here too, every reply token's raw logits handed to a recorder; sampling
(temperature > 0) goes through llama-cpp-python's own loop.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dr_core.llm.constraints import NumpyGrammarProcessor


@dataclass(frozen=True)
class LookupConfig:
    """Prompt-lookup drafting: match the last ``max_ngram``..``min_ngram`` tokens in the prompt
    and the reply so far, and propose up to ``max_draft`` tokens that followed the match.

    A rejected draft token still costs its share of the pass, so the draft
    length adapts: it doubles after a draft the model took whole, and shrinks to one more than
    the model took otherwise.
    """

    min_ngram: int = 3
    max_ngram: int = 6
    max_draft: int = 12
    first_draft: int = 4


@dataclass(frozen=True)
class GreedyResult:
    tokens: tuple[int, ...]  # the reply's tokens, the end token excluded
    finish_reason: str  # "stop" (end token or stop string) or "length"
    passes: int  # forward passes after the prompt's
    forced: int  # tokens the grammar forced
    drafted: int  # prompt-lookup tokens proposed
    accepted: int  # of those, the ones the model agreed with
    prefill_s: float = 0.0  # evaluating the prompt past its cached prefix


class PromptLookup:
    """Proposes the continuation of the longest recent n-gram match (the most recent one)."""

    def __init__(self, config: LookupConfig):
        self.config = config
        self.length = config.first_draft

    def update(self, proposed: int, kept: int) -> None:
        """Adapt the next draft's length to how much of this one the model took."""
        c = self.config
        self.length = min(c.max_draft, 2 * self.length) if kept == proposed else max(1, kept + 1)

    def draft(self, context: Sequence[int]) -> list[int]:
        c = self.config
        n_ctx = len(context)
        for n in range(min(c.max_ngram, n_ctx - 1), c.min_ngram - 1, -1):
            tail = list(context[n_ctx - n :])
            first = tail[0]
            # Latest match first: the reply's own recent lines, then the prompt's last demos.
            for start in range(n_ctx - n - 1, -1, -1):
                if context[start] == first and list(context[start : start + n]) == tail:
                    follow = list(context[start + n : start + n + self.length])
                    if follow:
                        return follow
        return []


class _ForcedRuns:
    """The tokens the grammar forces after each automaton state, found once per state."""

    def __init__(self, proc: NumpyGrammarProcessor, tokenize: Callable[[str], list[int]]):
        self.proc = proc
        self.tokenize = tokenize
        self._runs: dict[int, tuple[int, ...]] = {}

    def after(self, state: int) -> tuple[int, ...]:
        run = self._runs.get(state)
        if run is None:
            run = self._runs[state] = self._find(state)
        return run

    def _find(self, state: int) -> tuple[int, ...]:
        text = self.proc.automaton.forced(state)
        if not text:
            return ()
        ids = self.tokenize(text)[:-1]  # the model writes the run's last token itself
        spelled = "".join(self.proc.index.texts.get(t, "\x00") for t in ids)
        # Keep the run only if its tokens spell its start exactly (a tokenizer may normalise).
        return tuple(ids) if text.startswith(spelled) else ()


def _forward(llm: Any, tokens: Sequence[int], *, all_logits: bool) -> np.ndarray:
    """Evaluate ``tokens`` after the context; the logits of each of them (or of the last)."""
    n_past = llm.n_tokens
    llm._ctx.kv_cache_seq_rm(-1, n_past, -1)
    llm._batch.set_batch(batch=list(tokens), n_past=n_past, logits_all=all_logits)
    llm._ctx.decode(llm._batch)
    llm.input_ids[n_past : n_past + len(tokens)] = tokens
    llm.n_tokens = n_past + len(tokens)
    rows = len(tokens) if all_logits else 1
    # A view of llama.cpp's buffer (read before the next pass overwrites it).
    return np.ctypeslib.as_array(llm._ctx.get_logits(), shape=(rows, llm.n_vocab()))


def _prefill(llm: Any, prompt: Sequence[int], cached: int) -> np.ndarray:
    """Evaluate the prompt past the ``cached`` tokens the context already holds; the last
    token's logits."""
    n = max(0, min(cached, len(prompt) - 1))  # the last prompt token is evaluated again for its logits
    llm.n_tokens = n
    llm.eval(list(prompt[n:]))
    return np.ctypeslib.as_array(llm._ctx.get_logits_ith(-1), shape=(llm.n_vocab(),))


def greedy_decode(
    llm: Any,
    prompt: Sequence[int],
    proc: NumpyGrammarProcessor,
    *,
    cached: int,
    max_new_tokens: int,
    tokenize: Callable[[str], list[int]],
    lookup: LookupConfig | None = LookupConfig(),
    stop_check: Callable[[list[int]], bool] | None = None,
    record: Callable[[list[int], np.ndarray], None] | None = None,
) -> GreedyResult:
    """The greedy reply to ``prompt`` under ``proc``'s grammar (see the module docstring).

    ``llm`` is a ``llama_cpp.Llama`` whose context holds ``prompt``'s first ``cached`` tokens
    (from an earlier request). ``stop_check(tokens)`` ends the reply early (the caller's stop
    strings). ``record(ids, row)`` is called once per reply token, in order, with the tokens
    before it and the raw logits that predicted it (a forced token's too: passes with forced
    tokens then compute every position's logits), e.g. a
    :class:`~dr_core.llm.logprobs.LogprobRecorder`.
    """
    eos = set(proc.eos)
    runs = _ForcedRuns(proc, tokenize)
    drafter = PromptLookup(lookup) if lookup is not None else None
    room = max(1, llm.n_batch - 1)  # a pass holds at most n_batch tokens
    ids = list(prompt)  # the prompt, then the reply as it grows
    start = len(ids)
    t0 = time.perf_counter()
    logits = _prefill(llm, ids, cached)
    prefill_s = time.perf_counter() - t0
    passes = forced = drafted = accepted = 0

    def reply() -> list[int]:
        return ids[start:]

    def left() -> int:
        return max_new_tokens - (len(ids) - start)

    def choose(row: np.ndarray) -> int:
        return int(np.argmax(proc(ids, row)))

    def note(row: np.ndarray) -> None:  # row predicts the token appended next
        if record is not None:
            record(ids, row)

    def result(finish: str) -> GreedyResult:
        llm._ctx.kv_cache_seq_rm(-1, llm.n_tokens, -1)  # no rejected draft left in a saved state
        return GreedyResult(tuple(reply()), finish, passes, forced, drafted, accepted, prefill_s)

    while True:
        note(logits)
        tid = choose(logits)
        if tid in eos:
            return result("stop")
        ids.append(tid)
        if left() <= 0:
            return result("length")
        if stop_check is not None and stop_check(reply()):
            return result("stop")
        state = proc.state_of(0, reply())
        run = list(runs.after(state))[: min(room - 1, left())]
        # The state after the run, walked here: the grammar's own state cache only moves forward
        # with the reply, and the run's tokens join the reply after the pass.
        for t in run:
            state = proc.automaton.walk(state, proc.index.texts.get(t, "\x00"))
        draft = _valid_draft(proc, state, drafter.draft([*ids, *run]) if drafter else [])
        draft = draft[: max(0, min(room - 1 - len(run), left()))]
        rows = _forward(
            llm, [tid, *run, *draft], all_logits=bool(draft) or (record is not None and bool(run))
        )
        passes += 1
        drafted += len(draft)
        # rows[k] predicts the token after batch position k: run[k], then the draft's first.
        for k, t in enumerate(run):
            if record is not None:  # rows holds every position only when recording
                note(rows[k])
            ids.append(t)
        forced += len(run)
        if stop_check is not None and run and stop_check(reply()):
            llm.n_tokens -= len(draft)  # the draft is not part of the reply
            return result("stop")
        if not draft:
            logits = rows[-1]
            continue
        base = len(run)
        kept = 0
        for d in draft:
            row = rows[base + kept]
            if choose(row) != d:
                break
            note(row)
            ids.append(d)
            kept += 1
            if left() <= 0:
                break
        accepted += kept
        if drafter is not None:
            drafter.update(len(draft), kept)
        llm.n_tokens -= len(draft) - kept  # drop the rejected tail's cache entries
        if left() <= 0:
            return result("length")
        if stop_check is not None and kept and stop_check(reply()):
            return result("stop")
        logits = rows[base + kept]


def _valid_draft(proc: NumpyGrammarProcessor, st: int, draft: list[int]) -> list[int]:
    """The draft's longest start that the grammar allows from automaton state ``st``."""
    if not draft:
        return draft
    a = proc.automaton
    texts = proc.index.texts
    out = []
    for t in draft:
        if t in proc.eos or t not in texts:
            break
        st = a.walk(st, texts[t])
        if st == a.DEAD:
            break
        out.append(t)
    return out
