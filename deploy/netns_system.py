"""System plumbing for :mod:`deploy.netns`: shell commands, capability checks, stale cleanup.

:func:`run_tool`, :func:`terminate`, :func:`kill_namespace`, :func:`check_name` and
:data:`PREFIX_RE` are the pieces :mod:`deploy.netns` and :mod:`deploy.netns_shaping` build on.
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import shutil
import signal
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from deploy.netns_errors import NetnsError, NetnsUnavailableError

ETC_NETNS = Path("/etc/netns")
PREFIX_RE = re.compile(r"[a-z][a-z0-9]{0,7}")  # a namespace name prefix (see check_name)


def run_tool(argv: Sequence[str], *, timeout: float = 15.0, check: bool = True, stdin: str = ""):
    """Run ``argv`` (ip, tc, iptables...), its output captured; ``check``: NetnsError on failure.

    A missing tool raises :class:`NetnsUnavailableError`; no answer in ``timeout`` s, NetnsError.
    """
    try:
        out = subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout,
                             input=stdin)
    except FileNotFoundError as e:
        raise NetnsUnavailableError(f"{argv[0]}: not installed (apt-get install iproute2)") from e
    except subprocess.TimeoutExpired as e:
        raise NetnsError(f"{' '.join(argv)}: no answer after {timeout} s") from e
    if check and out.returncode != 0:
        raise NetnsError(f"{' '.join(argv)}: exit {out.returncode}: {out.stderr.strip()}")
    return out


def check_support(*, iptables: bool = False, probe: bool = False) -> None:
    """Raise :class:`NetnsUnavailableError` with the reason unless namespaces can be made here."""
    if not sys.platform.startswith("linux"):
        raise NetnsUnavailableError(f"network namespaces need Linux, this is {sys.platform}")
    if os.geteuid() != 0:
        raise NetnsUnavailableError(f"network namespaces need root (running as uid {os.geteuid()})")
    if not Path("/proc/self/ns/net").exists():
        raise NetnsUnavailableError("this kernel has no network namespaces (/proc/self/ns/net)")
    missing = [t for t in ("ip", "tc", *(("iptables",) if iptables else ())) if not shutil.which(t)]
    if missing:
        raise NetnsUnavailableError(
            f"missing tools {missing} (apt-get install -y iproute2 iptables)"
        )
    if probe:
        name = f"tdeprobe-{os.getpid()}-{secrets.token_hex(2)}-x"
        made = run_tool(["ip", "netns", "add", name], check=False)
        run_tool(["ip", "netns", "del", name], check=False)
        if made.returncode != 0:
            raise NetnsUnavailableError(f"cannot create a network namespace: {made.stderr.strip()}")


def list_namespaces() -> list[str]:
    """Names of every named network namespace on this machine (``ip netns list``)."""
    out = run_tool(["ip", "netns", "list"]).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def parse_namespace_name(name: str, prefix: str) -> tuple[int, str, str] | None:
    """``(creator pid, tag, host)`` of a namespace this tool named with ``prefix``, else None."""
    m = re.fullmatch(rf"{re.escape(prefix)}-(\d+)-([0-9a-f]{{4}})-([a-z][a-z0-9]*)", name)
    return (int(m[1]), m[2], m[3]) if m else None


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists (a namespace's creator, for cleanup_stale)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def namespace_pids(name: str) -> list[int]:
    """Processes running inside namespace ``name`` (none if it does not exist)."""
    out = run_tool(["ip", "netns", "pids", name], check=False).stdout.split()
    return [int(p) for p in out if p.isdigit()]


def kill_namespace(name: str) -> None:
    """SIGKILL what still runs inside namespace ``name`` (only ours), then delete it."""
    for pid in namespace_pids(name):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    run_tool(["ip", "netns", "del", name], check=False)
    shutil.rmtree(ETC_NETNS / name, ignore_errors=True)
    with contextlib.suppress(OSError):
        ETC_NETNS.rmdir()  # only if empty: iproute2's convention directory, made by us


def cleanup_stale(prefix: str = "tde", *, include_live: bool = False) -> list[str]:
    """Delete the namespaces this tool left with ``prefix`` whose creator is dead.

    ``include_live`` also removes those of running creators. Other namespaces (other
    prefixes, other tools) are never touched. Returns the names removed.
    """
    check_name(prefix, PREFIX_RE, "name_prefix")
    removed = []
    leftovers = [p.name for p in ETC_NETNS.iterdir()] if ETC_NETNS.is_dir() else []
    for name in dict.fromkeys([*list_namespaces(), *leftovers]):
        parsed = parse_namespace_name(name, prefix)
        if parsed is None or (not include_live and pid_alive(parsed[0])):
            continue
        kill_namespace(name)
        removed.append(name)
    return removed


def check_name(value: str, pattern: re.Pattern[str], what: str) -> str:
    """``value`` if it is a string matching ``pattern`` in full, else NetnsError naming ``what``."""
    if not isinstance(value, str) or not pattern.fullmatch(value):
        raise NetnsError(f"{what}: {value!r} must match {pattern.pattern}")
    return value


def terminate(proc: subprocess.Popen, grace_s: float = 2.0) -> None:
    """SIGTERM ``proc`` if it still runs, SIGKILL it after ``grace_s`` s; wait for it."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.terminate()
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(grace_s)
