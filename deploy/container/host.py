"""What the host needs before any container runs: root, and the tools (installed if missing)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from deploy.container.engine import CommandError, run
from deploy.container.errors import Skip

# tool -> its Debian package. debootstrap is needed only while no base tarball is cached.
REQUIRED = {"podman": "podman", "runc": "runc", "podman-compose": "podman-compose",
            "iptables": "iptables", "openssl": "openssl", "nsenter": "util-linux",
            "ip": "iproute2"}
OPTIONAL = {"debootstrap": "debootstrap"}
APT_S = 600


def check_root() -> None:
    if os.geteuid() != 0:
        raise Skip("needs root (podman as root, network namespaces)")


def ensure_tools(log: Path) -> str:
    """Install the missing tools with apt-get; returns what was done. :class:`Skip` when a
    required tool is missing and cannot be installed."""
    wanted = {**REQUIRED, **OPTIONAL}
    missing = [tool for tool in wanted if shutil.which(tool) is None]
    if not missing:
        return "podman, runc, podman-compose, debootstrap: installed already"
    packages = sorted({wanted[tool] for tool in missing})
    if shutil.which("apt-get") is None:
        _skip_if_required(missing, "and there is no apt-get to install them")
        return f"no apt-get: {', '.join(missing)} missing"
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    try:
        run(["apt-get", "update", "-qq"], timeout=APT_S, env=env, log=log)
        run(["apt-get", "install", "-y", "-qq", *packages], timeout=APT_S, env=env, log=log)
    except CommandError as e:
        _skip_if_required([t for t in missing if shutil.which(t) is None],
                          f"and apt-get could not install them ({e})")
    still = [tool for tool in missing if shutil.which(tool) is None]
    _skip_if_required(still, "after apt-get install")
    return f"installed {' '.join(packages)}" + (f" ({', '.join(still)} still missing)"
                                                if still else "")


def _skip_if_required(missing: list[str], why: str) -> None:
    required = [tool for tool in missing if tool in REQUIRED]
    if required:
        raise Skip(f"{', '.join(required)} not installed {why}")
