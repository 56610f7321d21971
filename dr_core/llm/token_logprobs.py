"""The record of why a model chose each token (:class:`TokenLogprobs`), as a
:class:`~dr_core.llm.base.Completion` holds it; how backends fill it is in
:mod:`dr_core.llm.logprobs`. Its own module so that base imports it without importing the
backends' wrappers, which import base.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class TokenAlternative:
    """One candidate token at a step: its text, log-probability, and whether the grammar
    allowed it (None: not known, e.g. a remote server's own grammar)."""

    token: str
    logprob: float
    allowed: bool | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"token": self.token, "logprob": self.logprob, "allowed": self.allowed}


@dataclass(frozen=True)
class TokenLogprobs:
    """One generated token: its text, its log-probability under the model (before any grammar
    mask), the top alternatives, its character offset in ``Completion.text``, and for local
    grammars how many tokens were allowed and the probability mass the model put on them."""

    token: str
    logprob: float
    top: tuple[TokenAlternative, ...]
    offset: int
    allowed_count: int | None = None
    allowed_mass: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "token": self.token,
            "logprob": self.logprob,
            "top": [a.to_dict() for a in self.top],
            "offset": self.offset,
            "allowed_count": self.allowed_count,
            "allowed_mass": self.allowed_mass,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TokenLogprobs:
        return cls(
            token=d["token"],
            logprob=float(d["logprob"]),
            top=tuple(TokenAlternative(**a) for a in d.get("top", ())),
            offset=int(d["offset"]),
            allowed_count=d.get("allowed_count"),
            allowed_mass=d.get("allowed_mass"),
        )


def logprobs_to_list(lp: tuple[TokenLogprobs, ...] | None) -> list[dict[str, Any]] | None:
    return None if lp is None else [t.to_dict() for t in lp]


def logprobs_from_list(raw: Sequence[Mapping[str, Any]] | None) -> tuple[TokenLogprobs, ...] | None:
    return None if raw is None else tuple(TokenLogprobs.from_dict(t) for t in raw)
