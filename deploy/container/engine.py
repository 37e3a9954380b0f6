"""podman as the container test runs it: its own containers.conf, its own network namespace,
and a record of everything it made, so that everything is removed again.

Every container, network and image it makes carries ``prefix`` (``tde-ct-<pid>``) in its
name; :meth:`Engine.remove_all` removes them and :meth:`Engine.leftovers` checks that
nothing with the prefix is left.
"""

from __future__ import annotations

import os
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

# runc (crun cannot lower its limits on some hosts: "setrlimit RLIMIT_NOFILE: Operation
# not permitted"), cgroupfs, no systemd journal, and no network unless one is asked for,
# so that a stray run never makes a bridge in the host's namespace. nproc 65536 or more
# fails with "error setting rlimit type 6" on such hosts.
CONTAINERS_CONF = """\
[containers]
netns = "none"
log_driver = "k8s-file"
default_ulimits = ["nofile=20000:20000", "nproc=32768:32768"]

[engine]
runtime = "runc"
cgroup_manager = "cgroupfs"
events_logger = "file"
"""


class CommandError(Exception):
    """A command failed or timed out; the message names it and ends with its stderr."""


def run(argv: list[str], *, timeout: float, env: dict | None = None, check: bool = True,
        log: Path | None = None) -> subprocess.CompletedProcess:
    """Run ``argv`` with its output captured (or written to ``log``)."""
    try:
        if log is None:
            done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, env=env)
        else:
            with log.open("a") as out:
                done = subprocess.run(argv, stdout=out, stderr=subprocess.STDOUT, text=True,
                                      timeout=timeout, env=env)
    except FileNotFoundError as e:
        raise CommandError(f"{argv[0]}: not installed") from e
    except subprocess.TimeoutExpired as e:
        raise CommandError(f"{' '.join(argv[:4])} ...: no answer after {timeout:.0f} s") from e
    if check and done.returncode != 0:
        tail = done.stderr if log is None else log.read_text(errors="replace")
        tail = " | ".join(tail.strip().splitlines()[-3:])
        raise CommandError(f"{' '.join(argv[:6])} ...: exit {done.returncode}: {tail}")
    return done


@dataclass
class Engine:
    """podman and podman-compose for one run of the container test."""

    workdir: Path
    prefix: str
    netns: str | None = None
    images: list[str] = field(default_factory=list)  # tags this run made: removed at the end
    mounted: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.conf = self.workdir / "containers.conf"
        self.conf.write_text(CONTAINERS_CONF)

    def env(self, **extra: str) -> dict:
        return {**os.environ, "CONTAINERS_CONF": str(self.conf), **extra}

    def podman(self, *args: str, timeout: float = 120, check: bool = True, in_netns: bool = False,
               log: Path | None = None) -> subprocess.CompletedProcess:
        """``podman ARGS``; with ``in_netns`` inside this run's network namespace."""
        return run(self.in_netns(["podman", *args]) if in_netns else ["podman", *args],
                   timeout=timeout, env=self.env(), check=check, log=log)

    def in_netns(self, argv: list[str]) -> list[str]:
        """``argv`` entered into the namespace with nsenter. Not `ip netns exec`: it remounts
        /sys, and runc then finds no cgroup mount ("no cgroup mount found in mountinfo")."""
        if self.netns is None:
            raise CommandError("no network namespace was made")
        return ["nsenter", f"--net=/run/netns/{self.netns}", *argv]

    def make_netns(self) -> None:
        """Create this run's network namespace (its loopback up). Compose's bridge, its
        port mapping and netavark's firewall rules all live in it, not on the host."""
        name = self.prefix
        run(["ip", "netns", "add", name], timeout=15)
        self.netns = name
        run(["ip", "-n", name, "link", "set", "lo", "up"], timeout=15)

    def mount_image(self, image: str) -> Path:
        """The image's file system, read-only, until :meth:`remove_all`."""
        path = self.podman("image", "mount", image).stdout.strip()
        self.mounted.append(image)
        return Path(path)

    def names(self, what: str) -> list[str]:
        """This run's containers (``what`` = "ps") or networks ("network")."""
        argv = ["ps", "-a", "--format", "{{.Names}}"] if what == "ps" else [
            "network", "ls", "--format", "{{.Name}}"]
        out = self.podman(*argv, check=False).stdout.split()
        return [n for n in out if n.startswith(self.prefix)]

    def remove_all(self) -> list[str]:
        """Remove every container, network, image and namespace this run made; returns the
        problems met (each step is tried even when an earlier one failed)."""
        problems = []
        steps = [
            *(("image", "unmount", image) for image in self.mounted),
            ("rm", "-f", "-t", "0", *self.names("ps")) if self.names("ps") else None,
            ("network", "rm", "-f", *self.names("network")) if self.names("network") else None,
            ("rmi", "-f", *self.images) if self.images else None,
        ]
        for step in (s for s in steps if s):
            try:
                self.podman(*step, timeout=120)
            except CommandError as e:
                problems.append(str(e))
        self.mounted.clear()
        if self.netns is not None:
            try:
                run(["ip", "netns", "delete", self.netns], timeout=15)
                self.netns = None
            except CommandError as e:
                problems.append(str(e))
        return problems

    def leftovers(self) -> list[str]:
        """Anything of this run still there: containers, networks, images, the namespace."""
        left = [f"container {n}" for n in self.names("ps")]
        left += [f"network {n}" for n in self.names("network")]
        left += [f"image {i}" for i in self.images
                 if self.podman("image", "exists", i, check=False).returncode == 0]
        netns = run(["ip", "netns", "list"], timeout=15, check=False).stdout.split()
        left += [f"network namespace {n}" for n in netns if n.startswith(self.prefix)]
        return left
