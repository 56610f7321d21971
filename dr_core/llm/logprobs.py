"""Why the model chose each token: its top alternatives, and what the grammar allowed.

A backend asked for ``GenerationSettings(top_logprobs=k)`` fills ``Completion.logprobs`` with
one :class:`TokenLogprobs` per generated token:

- local backends (llama.cpp, transformers) wrap their logits processor in a
  :class:`LogprobRecorder`, which reads the model's own distribution *before* the grammar mask
  (so a top alternative the grammar forbade still shows, flagged ``allowed=False``) and counts
  the tokens the mask let through and the probability mass they held;
- OpenAI-compatible servers give ``logprobs.content[*].top_logprobs`` where they support it
  (whatever the server computes; the grammar's verdict is unknown there: ``allowed=None``).

:func:`action_integers` maps tokens to the integers of an action-list reply.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from dr_core.llm.base import ClientWrapper, Completion, GenerationSettings
from dr_core.llm.token_logprobs import TokenAlternative, TokenLogprobs  # what Completion holds

MAX_TOP_LOGPROBS = 20  # the OpenAI API's limit; more is no use on a heat strip either


# -- local backends: record the distribution at each decoding step ---------------------------------


def _log_softmax(x: np.ndarray) -> np.ndarray:
    x = x.astype(np.float64)
    m = np.max(x[np.isfinite(x)]) if np.isfinite(x).any() else 0.0
    return x - (m + math.log(np.exp(x - m).sum()))


class LogprobRecorder:
    """A logits processor wrapped around the grammar's (or alone): at every step it keeps the
    top ``k`` tokens of the raw scores and, with a grammar, which of them the mask allowed.

    It sees a step's scores but not the token then drawn; that token is the first of the next
    step's ``input_ids`` (the last one is given to :meth:`finish`). One request per recorder.
    """

    def __init__(self, k: int, prompt_len: int, inner: Any = None, *, torch_scores: bool = False):
        self.k = int(k)
        self.prompt_len = prompt_len
        self.inner = inner
        self.torch_scores = torch_scores
        # per step: (top ids, top logprobs, allowed flags or None, allowed count, allowed mass)
        self.steps: list[tuple[np.ndarray, np.ndarray, np.ndarray | None, int | None, float | None]] = []
        self.chosen: list[tuple[int, float]] = []  # (token id, raw logprob) of each resolved step
        self._last_lp: np.ndarray | None = None

    def __call__(self, input_ids: Any, scores: Any) -> Any:
        if self.torch_scores:  # transformers: (batch, vocab) tensors; we decode one row
            gen = input_ids[0, self.prompt_len :].tolist()
            raw = scores[0].detach().float().cpu().numpy().copy()
        else:  # llama.cpp: the tokens so far and one row of numpy logits
            gen = [int(t) for t in input_ids[self.prompt_len :]]
            raw = np.array(scores, dtype=np.float32, copy=True)
        self._resolve(gen)
        out = self.inner(input_ids, scores) if self.inner is not None else scores
        lp = _log_softmax(raw)
        k = min(self.k, lp.shape[0])
        top = np.argpartition(-lp, k - 1)[:k]
        top = top[np.argsort(-lp[top])]
        flags, count, mass = None, None, None
        if self.inner is not None:
            row = out[0] if self.torch_scores else out
            ok = np.isfinite(row.detach().float().cpu().numpy() if self.torch_scores else np.asarray(row))
            flags = ok[top]
            count = int(ok.sum())
            mass = float(np.exp(lp[ok]).sum()) if count else 0.0
        self.steps.append((top, lp[top], flags, count, mass))
        self._last_lp = lp
        return out

    def _resolve(self, gen: Sequence[int]) -> None:
        # The tokens drawn at earlier steps; a step's logprob vector is only kept until then.
        n = len(self.steps)
        if n and len(gen) >= n and len(self.chosen) < n:
            tid = int(gen[n - 1])
            self.chosen.append((tid, float(self._last_lp[tid]) if self._last_lp is not None else 0.0))

    def finish(self, last_token: int | None) -> None:
        """The token drawn at the last step (None: unknown; that step is dropped)."""
        if len(self.chosen) < len(self.steps):
            if last_token is None or self._last_lp is None:
                self.steps.pop()
            else:
                self.chosen.append((int(last_token), float(self._last_lp[int(last_token)])))
        self._last_lp = None

    def result(
        self, token_text: Callable[[int], str], prefix_text: Callable[[Sequence[int]], str], text: str
    ) -> tuple[TokenLogprobs, ...]:
        """One entry per generated token whose text starts inside ``text`` (the reply after any
        stop-string cut). ``prefix_text(ids)`` decodes a run of tokens (for offsets)."""
        out = []
        ids = [t for t, _ in self.chosen]
        for i, ((tid, lp), (top, tlp, flags, count, mass)) in enumerate(
            zip(self.chosen, self.steps, strict=False)
        ):
            offset = len(prefix_text(ids[:i]))
            piece = token_text(tid)
            if offset >= len(text) and piece:  # cut off by a stop string (or an end token)
                break
            alts = tuple(
                TokenAlternative(
                    token=token_text(int(a)),
                    logprob=float(b),
                    allowed=None if flags is None else bool(flags[j]),
                )
                for j, (a, b) in enumerate(zip(top, tlp, strict=True))
            )
            out.append(TokenLogprobs(piece, lp, alts, offset, count, mass))
        return tuple(out)


def requested(settings: GenerationSettings) -> int:
    return int(getattr(settings, "top_logprobs", 0) or 0)


class LogprobsClient(ClientWrapper):
    """Wraps any client so that every request asks for the top ``k`` alternatives per token
    (the Retrieval tab's heat strip); backends that cannot give them leave ``logprobs`` None."""

    def __init__(self, inner: Any, k: int = 5):
        super().__init__(inner)
        self.k = k

    def complete(
        self, messages: Any, settings: GenerationSettings | None = None, constraint: Any = None
    ) -> Completion:
        s = replace(settings or GenerationSettings(), top_logprobs=self.k)
        return self.inner.complete(messages, s, constraint)


# -- remote backends ----------------------------------------------------------------------------


def from_openai(logprobs: Any, text: str) -> tuple[TokenLogprobs, ...] | None:
    """``choices[0].logprobs`` of an OpenAI chat completion (``{"content": [{"token",
    "logprob", "top_logprobs": [...]}, ...]}``), or None where the server gave none."""
    if not isinstance(logprobs, Mapping) or not isinstance(logprobs.get("content"), list):
        return None
    out, offset = [], 0
    for item in logprobs["content"]:
        if not isinstance(item, Mapping) or "token" not in item:
            return None
        tok = str(item["token"])
        tops = tuple(
            TokenAlternative(token=str(a.get("token", "")), logprob=_finite(a.get("logprob")))
            for a in item.get("top_logprobs") or ()
            if isinstance(a, Mapping)
        )
        # Offsets from the tokens' own texts: they concatenate to the reply on every server seen.
        out.append(TokenLogprobs(tok, _finite(item.get("logprob")), tops, min(offset, len(text))))
        offset += len(tok)
    return tuple(out)


def _finite(x: Any) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return -math.inf
    return v if not math.isnan(v) else -math.inf


# -- tokens -> action integers ------------------------------------------------------------------

_INT_RE = re.compile(r"-?\d+")
# An action list: only integers, commas and spaces inside (not a skill label's ``[cup]``).
_LIST_RE = re.compile(r"\[([-\d,\s]*)\]")


@dataclass(frozen=True)
class IntegerAlternative:
    """An alternative for one integer of the reply: ``text`` is the number the model would
    have written (``"4…"`` where it would have gone on with more digits we did not see),
    ``prob`` its probability, ``inside`` whether it lies in the field's allowed range."""

    text: str
    prob: float
    inside: bool


@dataclass(frozen=True)
class ActionInteger:
    """One integer of an action-list reply with the model's confidence and alternatives."""

    action: int  # 0-based action index in the reply
    field: int  # 0..6: ix, iy, iz, iroll, ipitch, iyaw, gripper
    value: int
    start: int  # character span in the reply
    end: int
    prob: float  # probability of exactly these digits (product over its tokens)
    low: int  # the allowed range of the field (the constraint's / codec's bins)
    high: int
    alternatives: tuple[IntegerAlternative, ...]
    tokens: tuple[int, ...]  # indices into Completion.logprobs

    @property
    def top_inside(self) -> bool:
        """Whether every shown alternative lies inside the allowed range."""
        return all(a.inside for a in self.alternatives)


def action_integers(
    text: str,
    logprobs: Sequence[TokenLogprobs],
    upper: Sequence[int],
    k: int = 5,
    lower: Sequence[int] | None = None,
) -> tuple[ActionInteger, ...]:
    """The integers of an action-list reply (``[[ix, iy, iz, r, p, y, g], ...]``), each with
    its tokens' probabilities aggregated.

    How: a number may span several tokens (SmolLM2 writes one digit per token). Its
    probability is the product of its tokens' probabilities: the chance the model wrote exactly
    these digits, given what came before. Its alternatives are one-token changes: at each of
    its tokens, an alternative token ``a`` gives the number "digits before + a" with
    probability P(digits before) * p(a). A digit ``a`` before the last token starts another
    number whose rest we did not see (shown as ``"4…"``); a non-digit after a digit ends the
    number early. The top ``k`` of these (the chosen number among them) are kept. ``lower``:
    the fields' smallest values where they are not 0 (the relative style's signed offsets);
    the integers of skill labels (``Move[cup_2, bin]``) are not action fields.
    """
    lows = tuple(int(v) for v in lower) if lower is not None else (0,) * len(upper)
    numbers = [m for lst in _LIST_RE.finditer(text) for m in _INT_RE.finditer(text, lst.start(1), lst.end(1))]
    out = []
    for n, m in enumerate(numbers):
        s, e = m.span()
        toks = [i for i, t in enumerate(logprobs) if t.offset < e and t.offset + max(len(t.token), 1) > s]
        field = n % 7
        hi = int(upper[field]) if field < len(upper) else 0
        lo = lows[field] if field < len(lows) else 0
        out.append(
            ActionInteger(
                action=n // 7,
                field=field,
                value=int(m.group()),
                start=s,
                end=e,
                prob=float(math.exp(sum(logprobs[i].logprob for i in toks))) if toks else float("nan"),
                low=lo,
                high=hi,
                alternatives=_alternatives(text, s, e, [logprobs[i] for i in toks], lo, hi, k),
                tokens=tuple(toks),
            )
        )
    return tuple(out)


def _inside(number: str, lo: int, hi: int) -> bool:
    # For "4…" too: a number within 0..hi starts with 4 exactly when 4 itself is within it.
    if number == "-":  # a bare sign: some negative number, allowed where the range has one
        return lo <= -1
    return re.fullmatch(r"-?\d+", number) is not None and lo <= int(number) <= hi


def _alternatives(
    text: str, s: int, e: int, toks: Sequence[TokenLogprobs], lo: int, hi: int, k: int
) -> tuple[IntegerAlternative, ...]:
    cands: dict[str, float] = {}
    before = 0.0  # log P(this number's tokens before the current one)
    for j, t in enumerate(toks):
        head = text[s : max(s, t.offset)]  # digits written before this token
        lead = text[t.offset : s] if t.offset < s else ""  # e.g. the space in a " 5" token
        last = j == len(toks) - 1
        for a in t.top or (TokenAlternative(t.token, t.logprob),):
            if a.token == t.token and not last:
                continue  # the chosen path: counted at the number's last token
            rest = a.token[len(lead) :] if a.token.startswith(lead) else None
            m = re.match(r"\d+", rest) if rest is not None else None
            if a.token == t.token:
                label = text[s:e]
            elif m:
                # At the last token the number is assumed to end where the chosen one ended;
                # at an earlier one its remaining digits are unseen.
                more = not last and m.end() == len(rest)
                label = head + m.group() + ("…" if more else "")
            elif rest is not None and not head and re.fullmatch(r"-\d*", rest):
                # A sign where the number starts: a negative number (the relative style's
                # offsets), its digits unseen unless the token carries them all.
                label = rest + ("…" if not last or rest == "-" else "")
            elif rest is not None and head:
                label = head  # a non-digit after some digits: the number ends early
            else:
                label = a.token.strip() or repr(a.token)
            p = math.exp(before + a.logprob)
            cands[label] = cands.get(label, 0.0) + p
        before += t.logprob
    ranked = sorted(cands.items(), key=lambda kv: -kv[1])[:k]
    return tuple(
        IntegerAlternative(text=lab, prob=p, inside=_inside(lab.rstrip("…"), lo, hi)) for lab, p in ranked
    )
