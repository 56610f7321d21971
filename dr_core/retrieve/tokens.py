"""Object-agnostic skill tokens and a bit-packed token index over a whole library.

From a skill sequence S: the verb set V(S), the verb-bigram set B(S) (consecutive labels), and
the coverage tokens T(S) = {"V:<verb>"} | {"B:<verb1>-><verb2>"} (paper, eq. for T(d)).

:class:`TokenIndex` stores, for N demos, one bit per (demo, token) packed into uint64 words, so
the plan similarity and the coverage greedy are a few vectorised popcounts over the library
instead of a Python loop over demos.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from dr_core.decompose.skills.labels import SkillLabel, as_label

SkillSeq = Sequence[SkillLabel | str | None]


@lru_cache(maxsize=65536)
def _verb_of_text(text: str) -> str:
    # A library repeats the same few hundred label strings; parse each once.
    return as_label(text).verb


def verbs_of(skills: SkillSeq) -> list[str]:
    """The verbs of a sequence in order; unlabelled (None) segments are skipped."""
    return [s.verb if isinstance(s, SkillLabel) else _verb_of_text(s) for s in skills if s is not None]


def verb_set(skills: SkillSeq) -> set[str]:
    """V(S)."""
    return set(verbs_of(skills))


def verb_bigrams(skills: SkillSeq) -> set[tuple[str, str]]:
    """B(S): pairs of verbs of consecutive labels."""
    v = verbs_of(skills)
    return set(zip(v, v[1:], strict=False))


def coverage_tokens(skills: SkillSeq) -> set[str]:
    """T(S) = {V:v for v in V(S)} | {B:v1->v2 for (v1, v2) in B(S)}."""
    v = verbs_of(skills)
    return {f"V:{x}" for x in v} | {f"B:{a}->{b}" for a, b in zip(v, v[1:], strict=False)}


def sorted_tokens(tokens: Iterable[str]) -> tuple[str, ...]:
    """Verb tokens first, then bigrams, each alphabetical: stable output for diffs and tests."""
    return tuple(sorted(tokens, key=lambda t: (not t.startswith("V:"), t)))


def _pack(rows: list[list[int]], width: int) -> np.ndarray:
    """Rows of column ids -> (N, ceil(width/64)) uint64 bit matrix."""
    words = max(1, (width + 63) // 64)
    bits = np.zeros((len(rows), words * 64), dtype=bool)
    if rows:
        r = np.repeat(np.arange(len(rows)), [len(c) for c in rows])
        c = np.fromiter((x for cols in rows for x in cols), dtype=np.int64, count=len(r))
        bits[r, c] = True
    # Little-endian bit order within each 64-bit word: column j is bit j % 64 of word j // 64.
    packed = np.packbits(bits.reshape(len(rows), words, 64), axis=2, bitorder="little")
    return packed.reshape(len(rows), words * 8).view(np.uint64).reshape(len(rows), words)


@dataclass(frozen=True)
class _Vocab:
    tokens: tuple[str, ...]
    index: dict[str, int]

    @classmethod
    def build(cls, token_lists: Iterable[Iterable[str]]) -> _Vocab:
        seen: dict[str, int] = {}
        for toks in token_lists:
            for t in toks:
                if t not in seen:
                    seen[t] = len(seen)
        return cls(tokens=tuple(seen), index=seen)


class TokenIndex:
    """Verb, bigram and coverage-token sets of N skill sequences, as packed bit matrices.

    Column order follows first appearance in library order, so building is deterministic.
    """

    def __init__(self, sequences: Sequence[SkillSeq]):
        verb_lists = [verbs_of(s) for s in sequences]
        verb_tok = [sorted({f"V:{v}" for v in vs}) for vs in verb_lists]
        bigram_tok = [sorted({f"B:{a}->{b}" for a, b in zip(vs, vs[1:], strict=False)}) for vs in verb_lists]
        self.size = len(sequences)
        self.lengths = np.array([len(vs) for vs in verb_lists], dtype=np.int64)  # |S_d|
        self._verbs = _Vocab.build(verb_tok)
        self._bigrams = _Vocab.build(bigram_tok)
        self.verb_bits = _pack(
            [[self._verbs.index[t] for t in ts] for ts in verb_tok], len(self._verbs.tokens)
        )
        self.bigram_bits = _pack(
            [[self._bigrams.index[t] for t in ts] for ts in bigram_tok], len(self._bigrams.tokens)
        )
        self.verb_counts = np.array([len(t) for t in verb_tok], dtype=np.int64)
        self.bigram_counts = np.array([len(t) for t in bigram_tok], dtype=np.int64)

    def __len__(self) -> int:
        return self.size

    @property
    def tokens(self) -> tuple[str, ...]:
        """Every coverage token present in the library (verbs first, then bigrams)."""
        return self._verbs.tokens + self._bigrams.tokens

    def _query(self, tokens: set[str], vocab: _Vocab, width_words: int) -> tuple[np.ndarray, int]:
        """Pack a query token set; also return how many of its tokens the library lacks."""
        q = np.zeros(width_words * 64, dtype=bool)
        missing = 0
        for t in tokens:
            j = vocab.index.get(t)
            if j is None:
                missing += 1
            else:
                q[j] = True
        packed = np.packbits(q.reshape(width_words, 64), axis=1, bitorder="little")
        return packed.reshape(-1).view(np.uint64), missing

    @staticmethod
    def _jaccard(bits: np.ndarray, counts: np.ndarray, q: np.ndarray, q_size: int) -> np.ndarray:
        inter = np.bitwise_count(bits & q).sum(axis=1, dtype=np.int64)
        union = counts + q_size - inter
        out = np.zeros(len(counts), dtype=np.float64)
        np.divide(inter, union, out=out, where=union > 0)  # J(empty, empty) = 0
        return out

    def plan_similarity(self, plan: SkillSeq, lam: float = 0.7) -> np.ndarray:
        """s_plan for every demo (paper eq. for s_plan), shape (N,)."""
        toks = coverage_tokens(plan)
        qv = {t for t in toks if t.startswith("V:")}
        qb = toks - qv
        pv, _ = self._query(qv, self._verbs, self.verb_bits.shape[1])
        pb, _ = self._query(qb, self._bigrams, self.bigram_bits.shape[1])
        jv = self._jaccard(self.verb_bits, self.verb_counts, pv, len(qv))
        jb = self._jaccard(self.bigram_bits, self.bigram_counts, pb, len(qb))
        return lam * jv + (1.0 - lam) * jb

    def column(self, token: str) -> np.ndarray:
        """(N,) bool: which demos contain ``token`` (all False if no demo does)."""
        if token.startswith("V:") and token in self._verbs.index:
            j, bits = self._verbs.index[token], self.verb_bits
        elif token.startswith("B:") and token in self._bigrams.index:
            j, bits = self._bigrams.index[token], self.bigram_bits
        else:
            return np.zeros(self.size, dtype=bool)
        return ((bits[:, j // 64] >> np.uint64(j % 64)) & np.uint64(1)).astype(bool)

    def document_frequency(self) -> dict[str, int]:
        """df(t) for every token present in the library."""
        out: dict[str, int] = {}
        for vocab, bits in ((self._verbs, self.verb_bits), (self._bigrams, self.bigram_bits)):
            if not vocab.tokens:
                continue
            unpacked = np.unpackbits(bits.view(np.uint8), axis=1, bitorder="little")
            df = unpacked.sum(axis=0, dtype=np.int64)
            out.update({t: int(df[j]) for t, j in vocab.index.items()})
        return out

    def tokens_of(self, i: int) -> set[str]:
        """T(d_i), decoded from the bit matrices."""
        out = set()
        for vocab, bits in ((self._verbs, self.verb_bits), (self._bigrams, self.bigram_bits)):
            row = np.unpackbits(bits[i : i + 1].view(np.uint8), bitorder="little")
            out.update(vocab.tokens[j] for j in np.flatnonzero(row[: len(vocab.tokens)]))
        return out
