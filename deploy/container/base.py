"""The local base image: Debian 12 with Python, made by debootstrap, cached as a tarball.

No registry needs to be reachable: the root file system comes from the Debian archive the
machine's apt already uses. The tarball is kept outside the repository (``CACHE_DIR``) and
reused by later runs; each run imports it as its own image and removes that image again.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from deploy.container.errors import Skip

CACHE_DIR = Path("/var/cache/tde/container")
TARBALL = "debian12-python3.tar"
SUITE = "bookworm"
DEFAULT_MIRROR = "http://deb.debian.org/debian"
PACKAGES = "python3,python3-venv,python3-pip"
# Debian's Python refuses `pip install .` without it (externally-managed-environment).
IMPORT_CHANGES = ("ENV PIP_BREAK_SYSTEM_PACKAGES=1",)
APT_SOURCES = (Path("/etc/apt/sources.list"), Path("/etc/apt/sources.list.d"))
DEBOOTSTRAP_TIMEOUT_S = 900


def mirror_from_sources(texts: list[str], suite: str = SUITE) -> str | None:
    """The first archive URL that apt sources (one-line or deb822 format) give for ``suite``."""
    for text in texts:
        for line in text.splitlines():
            words = re.sub(r"\[[^]]*\]", " ", line.split("#", 1)[0]).split()  # no [options]
            if len(words) >= 3 and words[0] == "deb" and words[2] == suite:
                return words[1]
        for stanza in re.split(r"\n\s*\n", text):
            fields = _deb822(stanza)
            if "deb" in fields.get("types", "").split() and suite in fields.get(
                    "suites", "").split() and fields.get("uris"):
                return fields["uris"].split()[0]
    return None


def machine_mirror() -> str:
    """The Debian archive of this machine's apt sources, or deb.debian.org."""
    texts = []
    for source in APT_SOURCES:
        files = sorted(source.glob("*")) if source.is_dir() else [source]
        texts += [f.read_text(errors="replace") for f in files
                  if f.is_file() and f.suffix in (".list", ".sources")]
    return mirror_from_sources(texts) or DEFAULT_MIRROR


def cached_tarball(cache_dir: Path, mirror: str, log: Path) -> tuple[Path, bool]:
    """The base tarball in ``cache_dir``, made with debootstrap first if it is not there.

    Returns (path, made now). Raises :class:`Skip` when debootstrap cannot fetch from the
    archive (or is missing): the test cannot run here, it has not failed.
    """
    tarball = cache_dir / TARBALL
    if tarball.is_file():
        return tarball, False
    if shutil.which("debootstrap") is None:
        raise Skip("debootstrap is not installed and no cached base image "
                   f"({tarball}) is there")
    cache_dir.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="rootfs-", dir=cache_dir))
    try:
        _debootstrap(work / "rootfs", mirror, log)
        partial = work / TARBALL
        subprocess.run(["tar", "-C", str(work / "rootfs"), "-cf", str(partial), "."],
                       check=True, capture_output=True, timeout=600)
        partial.replace(tarball)  # atomic: a run cut short leaves no half tarball
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return tarball, True


def import_command(tarball: Path, tag: str) -> list[str]:
    """The podman arguments that import ``tarball`` as image ``tag``."""
    changes = [arg for change in IMPORT_CHANGES for arg in ("--change", change)]
    return ["import", *changes, str(tarball), tag]


def _debootstrap(rootfs: Path, mirror: str, log: Path) -> None:
    argv = ["debootstrap", "--variant=minbase", f"--include={PACKAGES}", SUITE, str(rootfs),
            mirror]
    with log.open("w") as out:
        try:
            done = subprocess.run(argv, stdout=out, stderr=subprocess.STDOUT,
                                  timeout=DEBOOTSTRAP_TIMEOUT_S)
        except subprocess.TimeoutExpired as e:
            raise Skip(f"debootstrap from {mirror} took over {DEBOOTSTRAP_TIMEOUT_S} s "
                       f"(see {log})") from e
    if done.returncode != 0:
        tail = log.read_text(errors="replace").strip().splitlines()[-1:] or [""]
        raise Skip(f"no base image: debootstrap from the Debian archive {mirror} failed "
                   f"({tail[0][:160]}; see {log})")
    # What apt downloaded and its lists are not needed in the image.
    for junk in ("var/cache/apt/archives", "var/lib/apt/lists"):
        for path in (rootfs / junk).glob("*"):
            if path.is_file():
                path.unlink()


def _deb822(stanza: str) -> dict[str, str]:
    fields: dict[str, str] = {}
    for line in stanza.splitlines():
        if line.startswith("#") or ":" not in line or line[:1].isspace():
            continue
        key, value = line.split(":", 1)
        fields[key.strip().lower()] = value.strip()
    return fields
