"""Process lifecycle helpers shared by the Zenoh peers, the vehicle shim and the commands.

:func:`run_parsed` runs a parsed ``tde`` command (input errors: one line, exit 2);
:func:`install_stop` turns SIGINT/SIGTERM into a stop event; :func:`setup_logging`
gives every runtime process a role-tagged, rate-limited log (:class:`RateLimit`).
A child started by ``tde launch`` must not outlive the launcher, even when the
launcher is SIGKILLed and cannot stop it: with ``--exit-with-parent`` the child
watches its parent process id and stops itself when it changes (the child was
re-parented, so its parent is gone).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading

from common.errors import TdeError

#: How often the parent is checked, in seconds.
PARENT_POLL_S = 0.5

log = logging.getLogger("tde.runtime")


def run_parsed(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand; input errors print one line, exit 2."""
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # for the records of a run
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except TdeError as e:
        print(f"tde {args.command}: error: {e}", file=sys.stderr)
        return 2


def install_stop(args: argparse.Namespace, logger: logging.Logger = log) -> threading.Event:
    """SIGINT/SIGTERM (and, with --exit-with-parent, the parent's death) set the event."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if getattr(args, "exit_with_parent", False):
        watch_parent(stop, logger)
    return stop


def setup_logging(args: argparse.Namespace, role: str) -> None:
    """Log lines on stderr tagged with ``role``. The process's own lines (the ``tde.*``
    loggers: its start, the Sensors joining, progress every few rounds) at INFO;
    ``--quiet``: warnings and errors only; ``--verbose``: every round, and the INFO lines
    of everything else too."""
    verbose, quiet = getattr(args, "verbose", False), getattr(args, "quiet", False)
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        stream=sys.stderr,
        format=f"{role} %(levelname)s %(message)s",
    )
    logging.getLogger("tde").setLevel(logging.WARNING if quiet else logging.INFO)
    # the node logic logs every bad payload or plan: a flood of garbage must not flood the log
    for name in ("actor.node", "sensor.node"):
        logging.getLogger(name).addFilter(RateLimit())


class RateLimit(logging.Filter):
    """Pass the first ``first`` records of each message template, then one in ``every``."""

    def __init__(self, first: int = 20, every: int = 1000) -> None:
        super().__init__()
        self.first, self.every = first, every
        self.counts: dict[str, int] = {}

    def filter(self, record: logging.LogRecord) -> bool:
        n = self.counts[record.msg] = self.counts.get(record.msg, 0) + 1
        if n == self.first + 1:
            record.msg = f"{record.msg} (further ones: 1 in {self.every})"
        return n <= self.first + 1 or n % self.every == 0


def watch_parent(stop: threading.Event, log: logging.Logger,
                 poll_s: float = PARENT_POLL_S) -> threading.Thread:
    """Set ``stop`` once the current parent process is gone; returns the daemon thread."""
    parent = os.getppid()

    def watch() -> None:
        while not stop.wait(poll_s):
            if os.getppid() != parent:
                log.warning("parent process %d is gone; stopping", parent)
                stop.set()

    thread = threading.Thread(target=watch, name="parent-watch", daemon=True)
    thread.start()
    return thread
