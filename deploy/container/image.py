"""Building the project's image from deploy/Containerfile, and what is checked on it."""

from __future__ import annotations

import importlib.metadata
import json
from pathlib import Path

from deploy.container.checks import private_keys_in
from deploy.container.engine import CommandError, Engine
from deploy.container.errors import Failure

CA_BUNDLE = Path("/etc/ssl/certs/ca-certificates.crt")
BUILD_S = 1200
# The packages whose versions decide the numbers: shown for the image and this host.
VERSIONS_OF = ("numpy", "scipy", "clarabel", "eclipse-zenoh")
VERSIONS_PY = ("import importlib.metadata as m, json, sys; print(json.dumps("
               "{'python': sys.version.split()[0], **{p: m.version(p) for p in "
               + repr(VERSIONS_OF) + "}}))")


def build(engine: Engine, root: Path, base: str, tag: str, log: Path) -> None:
    """``podman build --from BASE``: deploy/Containerfile as users build it, with only its
    FROM swapped for the local base. pip inside the build uses the host's network and CA
    bundle (mounted for the build only: nothing of it lands in the image)."""
    argv = ["build", "--layers=false", "--network", "host", "--from", base,
            "-f", str(root / "deploy/Containerfile"), "-t", tag]
    if CA_BUNDLE.is_file():
        argv += ["-v", f"{CA_BUNDLE}:{CA_BUNDLE}:ro"]
    engine.images.append(tag)
    try:
        engine.podman(*argv, str(root), timeout=BUILD_S, log=log)
    except CommandError as e:
        raise Failure(f"podman build failed: {e} (whole log: {log})") from e


def check_user(engine: Engine, image: str) -> str:
    """The image's user, which must not be root; returns 'name (uid N)'."""
    user = engine.podman("image", "inspect", "--format", "{{.Config.User}}", image).stdout.strip()
    uid = engine.podman("run", "--rm", "--network", "none", "--entrypoint", "id", image,
                        "-u").stdout.strip()
    if user in ("", "root", "0") or uid in ("", "0"):
        raise Failure(f"the image runs as root (USER {user!r}, uid {uid!r})")
    return f"{user} (uid {uid})"


def check_no_keys(engine: Engine, image: str) -> None:
    """No ``*.key`` file and no PEM private key anywhere in the image's file system."""
    keys = private_keys_in(engine.mount_image(image))
    if keys:
        raise Failure(f"the image holds private keys: {', '.join(keys[:10])}")


def versions(engine: Engine, image: str) -> str:
    """One line: the image's Python and numeric packages, and this host's where they differ."""
    out = engine.podman("run", "--rm", "--network", "none", "--entrypoint", "python3", image,
                        "-c", VERSIONS_PY).stdout
    inside = json.loads(out)
    host = {p: _host_version(p) for p in VERSIONS_OF}
    parts = [f"python {inside.pop('python')}"]
    parts += [f"{p} {v}" + ("" if host[p] == v else f" (host {host[p]})")
              for p, v in inside.items()]
    return ", ".join(parts)


def _host_version(package: str) -> str:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "none"
