"""The container test's own logic, without podman: its checks, its key scan, its apt
sources parsing, its skips, and what it relies on in deploy/Containerfile and compose.yaml.

The container missions themselves run in ``make container-test`` (root and podman)."""

from __future__ import annotations

import copy
import os
import re
from pathlib import Path

import pytest

from deploy.container import base, checks, driver, host
from deploy.container.errors import Skip

ROOT = Path(__file__).resolve().parents[2]


def summary(sensors: int = 1, rounds: int = 61) -> dict:
    """The parts of an Actor's summary.json that the checks read."""
    return {
        "reached_goal": True, "cost": 102.89567342629981, "steps": 309, "bits_total": 6460,
        "bits_per_sensor": {str(s): 6460 for s in range(1, sensors + 1)},
        "sensor_starts": {str(s): [20, 13] for s in range(1, sensors + 1)},
        "actor_path": [[6, 29], [6, 28], [43, 25]], "rejected": 0,
        "verdicts": {"accepted": rounds * sensors, "malformed": 0, "stale": 0,
                     "duplicate": 0, "forged": 0},
        "links": {str(s): {"accepted_messages": rounds} for s in range(1, sensors + 1)},
        "runtime": {"rounds_communicated": rounds, "missing_at_start": [], "membership": []},
    }


def test_a_mission_like_the_reference_passes() -> None:
    ref = summary()
    got = copy.deepcopy(ref)
    got["cost"] += 1e-12  # the last bits of a float may differ: numpy builds differ
    assert checks.same_as_reference(got, ref) == []
    assert checks.mission_complete(got, 1) == []


@pytest.mark.parametrize(("key", "value"), [
    ("cost", 103.0), ("steps", 310), ("bits_per_sensor", {"1": 6461}),
    ("actor_path", [[6, 29], [7, 29], [43, 25]]), ("reached_goal", False),
])
def test_any_difference_from_the_reference_is_named(key, value) -> None:
    got = summary()
    got[key] = value
    problems = checks.same_as_reference(got, summary())
    assert len(problems) == 1 and problems[0].startswith(f"{key}:")


def test_a_lost_or_refused_payload_fails_the_mission() -> None:
    stale = summary()
    stale["verdicts"].update(accepted=60, stale=1)
    assert checks.mission_complete(stale, 1) == [
        "60 payloads accepted, expected 61 rounds x 1 Sensors", "1 payloads stale"]
    left = summary(sensors=3)
    left["runtime"]["membership"] = [{"t": 4, "sensor": 2, "event": "left"}]
    assert [p.split(":")[0] for p in checks.mission_complete(left, 3)] == ["membership changed"]
    assert checks.mission_complete(summary(), 3)[0].startswith("61 payloads accepted")


def killed(t_left: int = 12, accepted_by_killed: int = 12) -> dict:
    s = summary(sensors=2)
    s["runtime"]["membership"] = [{"t": t_left, "sensor": 2, "event": "left", "at": 1.0}]
    s["links"]["2"]["accepted_messages"] = accepted_by_killed
    s["verdicts"]["accepted"] = 61 + accepted_by_killed
    return s


def test_a_killed_sensor_must_have_left_mid_mission_and_the_others_stayed() -> None:
    assert checks.killed_sensor_dropped(killed(), killed=2, kept=[1]) == []
    never_left = summary(sensors=2)
    assert "no 'left' event" in checks.killed_sensor_dropped(never_left, 2, [1])[0]
    late = killed(t_left=61)
    assert "not mid-mission" in checks.killed_sensor_dropped(late, 2, [1])[0]
    short = killed()
    short["links"]["1"]["accepted_messages"] = 60
    assert checks.killed_sensor_dropped(short, 2, [1]) == [
        "Sensor 1: 60 payloads accepted, expected 61"]
    # left during round 12 after its payload of round 12 was in: rounds 0..12 delivered
    assert checks.killed_sensor_dropped(killed(accepted_by_killed=13), 2, [1]) == []
    assert checks.killed_sensor_dropped(killed(accepted_by_killed=14), 2, [1]) == [
        "Sensor 2: 14 payloads accepted before it left in round 12"]
    assert "accepted before it left" in checks.killed_sensor_dropped(
        killed(accepted_by_killed=0), 2, [1])[0]
    lost = killed()
    lost["reached_goal"] = False
    assert checks.killed_sensor_dropped(lost, 2, [1]) == ["the goal was not reached"]


PEM = ("-----BEGIN PRIVATE KEY-----\n"
       "MIGHAgEAMBMGByqGSM49AgEGCCqGSM49AwEHBG0wawIBAQQgq2Xh3gIY1e0n1m5T\n"
       "-----END PRIVATE KEY-----\n")


def test_the_key_scan_finds_key_files_and_pem_keys_but_not_code_naming_them(tmp_path) -> None:
    (tmp_path / "etc" / "tde" / "tls").mkdir(parents=True)
    (tmp_path / "etc" / "tde" / "tls" / "actor.key").write_text("anything")
    (tmp_path / "opt").mkdir()
    (tmp_path / "opt" / "bundle.pem").write_text(PEM)
    (tmp_path / "opt" / "config.py").write_text('want = "PRIVATE KEY-----"\n')
    (tmp_path / "opt" / "cacert.pem").write_text(
        "-----BEGIN CERTIFICATE-----\nMIIBszCCAVmgAwIBAgIUQ\n-----END CERTIFICATE-----\n")
    (tmp_path / "proc").mkdir()
    (tmp_path / "proc" / "x.key").write_text("not a file system of the image")
    (tmp_path / "opt" / "link.key").symlink_to("/nonexistent/elsewhere.key")
    assert sorted(checks.private_keys_in(tmp_path)) == ["/etc/tde/tls/actor.key",
                                                       "/opt/bundle.pem"]


DEB822 = """Types: deb
# http://snapshot.debian.org/archive/debian/20250520T000000Z
URIs: http://deb.debian.org/debian
Suites: bookworm bookworm-updates
Components: main

Types: deb
URIs: http://deb.debian.org/debian-security
Suites: bookworm-security
Components: main
"""


def test_the_archive_comes_from_apt_sources_in_either_format() -> None:
    assert base.mirror_from_sources([DEB822]) == "http://deb.debian.org/debian"
    one_line = "deb [arch=amd64 signed-by=/k.gpg] http://mirror.example/debian bookworm main\n"
    other = "deb https://packages.cloud.google.com/apt cloud-sdk-bookworm main\n"
    assert base.mirror_from_sources([other, one_line]) == "http://mirror.example/debian"
    assert base.mirror_from_sources([other]) is None
    assert "ENV PIP_BREAK_SYSTEM_PACKAGES=1" in base.import_command(Path("b.tar"), "t")


def test_without_root_it_skips_with_one_line(monkeypatch, capsys) -> None:
    monkeypatch.setattr(host.os, "geteuid", lambda: 1000)
    assert driver.main(["--out", "/nonexistent/never-made"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines == ["container-test: SKIP: needs root (podman as root, network namespaces)"]


def test_without_podman_or_apt_it_skips_naming_what_is_missing(monkeypatch, tmp_path) -> None:
    present = {"runc", "iptables", "openssl", "nsenter", "ip", "debootstrap"}
    monkeypatch.setattr(host.shutil, "which", lambda tool: tool if tool in present else None)
    with pytest.raises(Skip, match=r"^podman, podman-compose not installed and there is no "
                                   r"apt-get"):
        host.ensure_tools(tmp_path / "apt.log")
    present = (present | {"podman", "podman-compose"}) - {"debootstrap"}
    # debootstrap is needed only to make the base tarball: a cached one will do
    assert host.ensure_tools(tmp_path / "apt.log") == "no apt-get: debootstrap missing"


def test_the_containerfile_users_build_is_the_one_tested() -> None:
    """One Containerfile, FROM a normal Python image (the test swaps it with --from), run as
    a user that is not root."""
    found = []
    for folder, dirs, files in os.walk(ROOT):
        dirs[:] = [d for d in dirs if not d.startswith(".") and d not in ("runs", "build")]
        found += [Path(folder, f).relative_to(ROOT).as_posix() for f in files
                  if re.fullmatch(r"(Containerfile|Dockerfile)(\..*)?", f)]
    assert found == ["deploy/Containerfile"]
    lines = (ROOT / "deploy" / "Containerfile").read_text().splitlines()
    froms = [line.split()[1] for line in lines if line.startswith("FROM ")]
    assert len(froms) == 1 and froms[0].startswith("docker.io/library/python:3.11")
    users = [line.split()[1] for line in lines if line.startswith("USER ")]
    assert users and users[-1] not in ("root", "0")


def test_compose_runs_as_is_and_the_test_only_sets_its_variables() -> None:
    text = (ROOT / "deploy" / "compose.yaml").read_text()
    body = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#"))
    variables = set(re.findall(r"\$\{(\w+)", body))
    assert variables == {"TDE_IMAGE", "TDE_TLS", "TDE_RUNS"}
    assert not re.search(r"\$\{\w+\}", body), "every variable needs a default"
    assert "image: ${TDE_IMAGE:-localhost/tde:latest}" in body
