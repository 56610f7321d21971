"""Every handler error reaches the user as a gr.Error, never as a traceback.

Gradio renders a toast's message as HTML, so text such as ``<task>/...`` would vanish: every
message shown through here is HTML-escaped first (:func:`toast_text`).
"""

from __future__ import annotations

import functools
import html
import logging
from collections.abc import Callable
from typing import Any, TypeVar

import gradio as gr

from dr_core.exceptions import DRError

log = logging.getLogger("dr.ui")
F = TypeVar("F", bound=Callable[..., Any])


class _ShownError(gr.Error):
    """A gr.Error whose message is already escaped (so nested handlers do not escape it twice)."""


def toast_text(message: object) -> str:
    """``message`` as plain text in Gradio's HTML toast: ``<``, ``>`` and ``&`` shown as typed."""
    return html.escape(str(message), quote=False)


def error(message: object, **kwargs: Any) -> gr.Error:
    """A gr.Error that shows ``message`` verbatim; ``raise error(...)``."""
    kwargs.setdefault("print_exception", False)
    return _ShownError(toast_text(message), **kwargs)


def warning(message: object, **kwargs: Any) -> None:
    gr.Warning(toast_text(message), **kwargs)


def info(message: object, **kwargs: Any) -> None:
    gr.Info(toast_text(message), **kwargs)


def ui_handler(fn: F) -> F:
    """Turn DRErrors (which already say what is wrong and what is valid) into gr.Error, and
    anything unexpected into a short gr.Error while the traceback goes to the server log.
    A plain gr.Error raised inside ``fn`` is shown with its text escaped as well."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except _ShownError:
            raise
        except gr.Error as e:
            raise error(e.message, duration=e.duration, visible=e.visible, title=e.title) from None
        except DRError as e:
            raise error(e) from None
        except Exception as e:
            log.exception("handler %s failed", fn.__name__)
            raise error(
                f"internal error in {fn.__name__} ({type(e).__name__}: {e}); details are in the server log"
            ) from None

    return wrapper  # type: ignore[return-value]
