"""Errors of the demo importers (all subclass :class:`dr_core.exceptions.LibraryError`)."""

from __future__ import annotations

from dr_core.exceptions import LibraryError


class RLBenchImportError(LibraryError):
    """An RLBench dataset folder or episode cannot be read; the message names the file."""


class UnsafePickleError(RLBenchImportError):
    """A pickle asked for a global outside the allow-list (it may try to run code)."""
