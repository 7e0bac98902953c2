"""Exceptions raised on purpose by augmap.

Everything augmap raises deliberately derives from :class:`AugmapError`, so callers (the CLI, the
server) can turn any of them into a clear message or a 4xx answer.
"""

from __future__ import annotations


class AugmapError(Exception):
    """Base class of every error augmap raises on purpose."""


class InputError(AugmapError, ValueError):
    """Bad input: a file, field, line or value that cannot be accepted.

    The message names where the problem is (file, line, field) and what the value was.
    """


class LimitError(InputError):
    """Input that is well formed but asks for more than a limit of :mod:`augmap.limits` allows
    (pixels, cells, vertices, bytes); the message names the limit and how to raise it."""


class NotAvailableError(AugmapError):
    """A feature that is not available here (a missing optional dependency or backend)."""


class StateError(AugmapError):
    """An operation that is not allowed in the current state (e.g. HMD tracking lost)."""
