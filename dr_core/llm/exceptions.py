"""Errors of the LLM clients. Each says what went wrong and what to do about it."""

from __future__ import annotations

from typing import Any

from dr_core.exceptions import ConfigError, DRError


class LLMError(DRError):
    """Base class of every error raised on purpose by :mod:`dr_core.llm`."""


class LLMConfigError(LLMError, ConfigError):
    """A backend name, model path or setting is invalid."""


class BackendUnavailableError(LLMError):
    """An optional dependency or a model file of a backend is missing."""


class LLMConnectionError(LLMError):
    """The endpoint could not be reached (refused, DNS, TLS, reset)."""


class LLMTimeoutError(LLMError):
    """The endpoint did not answer within the configured timeout."""


class LLMServerError(LLMError):
    """The endpoint answered with an HTTP error or a reply that is not a chat completion."""

    def __init__(self, message: str, *, status: int | None = None, body: str = ""):
        super().__init__(message)
        self.status = status
        self.body = body

    def __reduce__(self) -> Any:  # keyword-only fields: pickle (the LLM worker's pipe) needs help
        return (_rebuild, (type(self), str(self), {"status": self.status, "body": self.body}))


class ConstraintViolation(LLMError, ValueError):
    """A reply does not follow the output grammar (raised by ``OutputConstraint.validate``)."""


class ConstraintFailedError(LLMError):
    """Every attempt of a constrained request gave an invalid reply.

    ``attempts`` holds ``(reply text, error message)`` per attempt, so a caller can put the
    failure in its trace instead of a default action.
    """

    def __init__(self, message: str, *, attempts: list[tuple[str, str]], completions: list[Any]):
        super().__init__(message)
        self.attempts = attempts
        self.completions = completions

    def __reduce__(self) -> Any:
        return (
            _rebuild,
            (type(self), str(self), {"attempts": self.attempts, "completions": self.completions}),
        )


class ReplayMissError(LLMError):
    """Replay mode found no recorded reply for a request."""


class LLMWorkerCrashedError(LLMError):
    """The child process running a native model died (``exitcode`` < 0: killed by a signal)."""

    def __init__(self, message: str, *, exitcode: int | None = None):
        super().__init__(message)
        self.exitcode = exitcode

    def __reduce__(self) -> Any:
        return (_rebuild, (type(self), str(self), {"exitcode": self.exitcode}))


def _rebuild(cls: type, message: str, fields: dict[str, Any]) -> Exception:
    return cls(message, **fields)


class LLMCancelledError(LLMError):
    """A request was cancelled (the dashboard's stop button) before the model answered."""
