"""The two ways the container test stops early."""

from __future__ import annotations


class Skip(Exception):  # noqa: N818 (a verdict, not an error)
    """The test cannot run here (no root, no podman, no archive): say why, exit 0."""


class Failure(Exception):  # noqa: N818
    """The image or a container mission is wrong: say what, exit 1."""
