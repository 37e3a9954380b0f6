"""The typed errors of tde. Every error caused by untrusted input derives from
:class:`TdeError`, so callers (the CLI, the runtime loops) catch one class,
log it and count it, and never see a raw exception from bad bytes or files."""

from __future__ import annotations

import numbers


class TdeError(Exception):
    """Base class of every input error tde raises on purpose."""


class UserError(TdeError):
    """A problem with a command-line flag or argument."""


def is_int(value: object, *, numpy: bool = False) -> bool:
    """True for an ``int`` that is not a ``bool`` (with ``numpy=True``, numpy integers
    too): the integer check of every validator of untrusted input."""
    kinds = numbers.Integral if numpy else int
    return isinstance(value, kinds) and not isinstance(value, bool)
