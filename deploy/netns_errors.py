"""Errors of the namespace tool."""

from __future__ import annotations

from common.errors import TdeError


class NetnsError(TdeError):
    """A namespace command or a network description failed; the message says which."""


class NetnsUnavailableError(NetnsError):
    """No root, no network namespaces or a missing tool; the message gives the reason."""
