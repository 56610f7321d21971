"""The text of every token of a tokenizer (:class:`TokenVocab`), for masking logits to a grammar.

Shared by the constraint's own logits processor (:mod:`dr_core.llm.constraints`) and the
xgrammar one (:mod:`dr_core.llm.xgrammar_masks`), which import it and not each other.
(Not to be confused with :class:`dr_core.retrieve.TokenIndex`, the demos' skill tokens.)
"""

from __future__ import annotations

import re
import weakref
from typing import Any


def _bytes_to_unicode() -> dict[int, str]:
    # The GPT-2 byte-level BPE alphabet: printable bytes map to themselves, the rest to 256+.
    bs = list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1))
    bs += list(range(ord("®"), ord("ÿ") + 1))
    cs = bs[:]
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return dict(zip(bs, map(chr, cs), strict=True))


_ASCII = frozenset(chr(i) for i in range(32, 127)) | {"\n", "\t"}


class TokenVocab:
    """The text of every ordinary token of a tokenizer, and a trie of them per alphabet.

    Token text is recovered exactly for byte-level BPE (GPT-2, Llama-3, Qwen, SmolLM) and
    SentencePiece vocabularies; tokens that are partial UTF-8 sequences are left out (a grammar
    over ASCII never needs them).
    """

    def __init__(self, tokenizer: Any):
        special = set(getattr(tokenizer, "all_special_ids", []) or [])
        vocab: dict[str, int] = tokenizer.get_vocab()
        pieces = list(vocab)
        byte_level = any("Ġ" in p for p in pieces)
        sentencepiece = not byte_level and any(p.startswith("▁") for p in pieces)
        decoder = {c: b for b, c in _bytes_to_unicode().items()}
        self.texts: dict[int, str] = {}
        for piece, tid in vocab.items():
            if tid in special:
                continue
            text: str | None
            if byte_level:
                try:
                    text = bytes(decoder[c] for c in piece).decode("utf-8")
                except (KeyError, UnicodeDecodeError):
                    text = None
            elif sentencepiece:
                text = None if re.fullmatch(r"<0x[0-9A-Fa-f]{2}>", piece) else piece.replace("▁", " ")
            else:
                text = tokenizer.decode([tid])
            if text:
                self.texts[tid] = text
        self._tries: dict[frozenset[str], dict] = {}

    def trie(self, alphabet: frozenset[str]) -> dict:
        """Trie of the tokens spelled only with ``alphabet``: {char: node}, ids under key None.

        An ASCII alphabet gets the one trie of every ASCII token: a grammar walks it as fast
        (a character it cannot read ends the branch), and each plan's grammar (other object
        names, other letters) would otherwise build its own trie on every request.
        """
        if alphabet <= _ASCII:
            alphabet = _ASCII
        t = self._tries.get(alphabet)
        if t is None:
            t = {}
            for tid, text in self.texts.items():
                if all(c in alphabet for c in text):
                    node = t
                    for c in text:
                        node = node.setdefault(c, {})
                    node.setdefault(None, []).append(tid)
            self._tries[alphabet] = t
        return t


# Weak keys: an index lives as long as its tokenizer (an id()-keyed dict could hand a stale
# index to a new tokenizer that reuses a freed id).
_TOKEN_VOCABS: weakref.WeakKeyDictionary[Any, TokenVocab] = weakref.WeakKeyDictionary()


def token_vocab(tokenizer: Any) -> TokenVocab:
    """The (per-process cached) :class:`TokenVocab` of a tokenizer object."""
    try:
        idx = _TOKEN_VOCABS.get(tokenizer)
    except TypeError:  # not weak-referenceable: no caching
        return TokenVocab(tokenizer)
    if idx is None:
        idx = _TOKEN_VOCABS[tokenizer] = TokenVocab(tokenizer)
    return idx
