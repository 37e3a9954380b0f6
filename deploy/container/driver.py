"""``make container-test``: build the image and run the container missions, step by step.

Exit status 0 when every check passed, or when the test cannot run here (no root, no
podman, no Debian archive: one ``SKIP`` line says which); 1 when the image or a mission is
wrong. Whatever happens, everything the run made is removed (containers, networks,
the images it built or imported, the network namespace); the base tarball stays cached.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from deploy.container import base, checks, compose, host, image, missions
from deploy.container.engine import CommandError, Engine
from deploy.container.errors import Failure, Skip

ROOT = Path(__file__).resolve().parents[2]
STEPS = 10
EXIT = {"passed": 0, "skipped": 0, "failed": 1, "interrupted": 130}


class Progress:
    """Prints one line when a step starts and one when it ends, with its time."""

    def __init__(self) -> None:
        self.n = 0
        self.times: dict[str, float] = {}
        self.t0 = time.monotonic()

    @contextlib.contextmanager
    def step(self, name: str) -> Iterator[list[str]]:
        self.n += 1
        say(f"[{self.n}/{STEPS}] {name} ...")
        t = time.monotonic()
        detail: list[str] = []
        yield detail
        self.times[name] = round(time.monotonic() - t, 1)
        say(f"[{self.n}/{STEPS}] {name}: {self.times[name]:.1f} s"
            + (f" ({'; '.join(detail)})" if detail else ""))

    def total(self) -> float:
        return round(time.monotonic() - self.t0, 1)


def say(line: str) -> None:
    print(f"container-test: {line}", flush=True)


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m deploy.container", description=__doc__.split(
        "\n\n")[0])
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "container-test",
                   help="summaries, logs and times.json (default runs/container-test)")
    p.add_argument("--cache", type=Path, default=base.CACHE_DIR,
                   help=f"where the base tarball is kept between runs (default {base.CACHE_DIR})")
    p.add_argument("--mirror", help="Debian archive for debootstrap (default: apt's own)")
    p.add_argument("--base", help="an existing image to build FROM instead of the cached "
                   "Debian base (kept: never removed)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    try:
        host.check_root()
    except Skip as e:
        say(f"SKIP: {e}")
        return 0
    signal.signal(signal.SIGTERM, _exit_on_signal)
    shutil.rmtree(args.out / "logs", ignore_errors=True)  # this run's logs only
    (args.out / "logs").mkdir(parents=True)
    progress = Progress()
    with tempfile.TemporaryDirectory(prefix="tde-ct-") as tmp:
        engine = Engine(Path(tmp), prefix=f"tde-ct-{os.getpid()}")
        verdict = _clean_up(engine, progress, args.out, _run_guarded(args, engine, progress))
    (args.out / "times.json").write_text(json.dumps(
        {"steps_s": progress.times, "total_s": progress.total(), "verdict": verdict}, indent=1))
    return EXIT[verdict]


def _run_guarded(args: argparse.Namespace, engine: Engine, progress: Progress) -> str:
    """Run every step; the verdict ("passed" only if the clean-up goes well, too)."""
    try:
        _run(args, engine, progress)
    except Skip as e:
        say(f"SKIP: {e}")
        return "skipped"
    except (Failure, CommandError) as e:
        say(f"FAIL: {e}")
        return "failed"
    except KeyboardInterrupt:
        say("interrupted")
        return "interrupted"
    return "passed"


def _run(args: argparse.Namespace, engine: Engine, progress: Progress) -> None:
    logs = args.out / "logs"
    with progress.step("tools") as detail:
        detail.append(host.ensure_tools(logs / "apt.log"))
    with progress.step("base image") as detail:
        base_image = _base_image(args, engine, detail, logs)
    tag = f"localhost/{engine.prefix}:latest"
    with progress.step("build deploy/Containerfile") as detail:
        image.build(engine, ROOT, base_image, tag, logs / "build.log")
        detail.append(f"podman build --from {base_image}")
    with progress.step("image checks") as detail:
        detail.append(f"user {image.check_user(engine, tag)}")
        image.check_no_keys(engine, tag)
        detail.append("no private key in it")
        detail.append(image.versions(engine, tag))
    network = f"{engine.prefix}-net"
    setup = missions.Setup(root=ROOT, engine=engine, image=tag, out=args.out, network=network)
    with progress.step("reference runs (tde launch, 1 and 3 Sensors)") as detail:
        refs = {1: missions.reference(setup, 1), 3: missions.reference(setup, None)}
        detail += [_outcome(refs[n]) for n in refs]
    with progress.step("network namespace and podman network") as detail:
        _network(engine, network)
        detail.append(f"ip netns {engine.netns}, podman network {network}")
    with progress.step("two containers: Actor + 1 Sensor, tcp") as detail:
        got = missions.two_containers(setup)
        _expect(checks.mission_complete(got, 1) + checks.same_as_reference(got, refs[1]),
                "two-container mission")
        detail.append(_outcome(got) + ": the same as tde launch")
    with progress.step("podman kill of a Sensor container mid-mission") as detail:
        got, status = missions.killed_sensor(setup)
        _expect(checks.killed_sensor_dropped(got, killed=2, kept=[1]), "killed-Sensor mission")
        left = [e["t"] for e in got["runtime"]["membership"] if e["event"] == "left"]
        detail.append(f"Sensor 2 killed (exit {status}), left in round {left[0]}; "
                      + _outcome(got))
    with progress.step("compose: Actor + 3 Sensors, mutual TLS, access control") as detail:
        compose.make_certs(ROOT, engine.workdir / "tls")
        got = compose.compose_mission(setup, engine.workdir / "tls")
        _expect(checks.mission_complete(got, 3) + checks.same_as_reference(got, refs[3]),
                "compose mission")
        detail.append(_outcome(got) + ": the same as tde launch")


def _base_image(args: argparse.Namespace, engine: Engine, detail: list[str], logs: Path) -> str:
    """The image to build FROM: ``--base`` as given, or the cached Debian tarball imported."""
    if args.base:
        tag, how = args.base, f"{args.base}, given"
    else:
        mirror = args.mirror or base.machine_mirror()
        tarball, made = base.cached_tarball(args.cache, mirror, logs / "debootstrap.log")
        tag = f"localhost/{engine.prefix}-base:latest"
        engine.images.append(tag)
        engine.podman(*base.import_command(tarball, tag), timeout=600)
        how = f"{'made by debootstrap from ' + mirror if made else 'cached'}: {tarball}"
    try:
        engine.podman("run", "--rm", "--network", "none", tag, "true", timeout=120)
    except CommandError as e:
        raise Skip(f"podman cannot run a container here: {e}") from e
    detail.append(how)
    return tag


def _network(engine: Engine, network: str) -> None:
    try:
        engine.make_netns()
    except CommandError as e:
        raise Skip(f"cannot make a network namespace: {e}") from e
    engine.podman("network", "create", network)


def _expect(problems: list[str], what: str) -> None:
    if problems:
        raise Failure(f"{what}: " + "; ".join(problems))


def _outcome(s: dict) -> str:
    bits = ", ".join(f"{k}: {v}" for k, v in s["bits_per_sensor"].items())
    return (f"goal {'reached' if s['reached_goal'] else 'NOT reached'}, cost {s['cost']:.3f}, "
            f"{s['steps']} steps, bits {{{bits}}}, {s['verdicts']['accepted']} accepted")


def _clean_up(engine: Engine, progress: Progress, out: Path, verdict: str) -> str:
    progress.n = STEPS - 1  # numbered last even when the run stopped early
    with progress.step("clean-up") as detail:
        problems = engine.remove_all()
        problems += engine.leftovers()
        _give_back(out)
        detail.append("LEFT: " + "; ".join(problems) if problems else "nothing left")
    if problems:
        say(f"FAIL: the clean-up left {'; '.join(problems)}")
        return "failed"
    if verdict == "passed":
        say(f"PASS in {progress.total():.0f} s (summaries, logs, times.json in {out})")
    return verdict


def _give_back(out: Path) -> None:
    """The results folders were the container user's: give them to the repository's owner."""
    owner = ROOT.stat()
    for folder, _, files in os.walk(out):
        for path in [folder, *(os.path.join(folder, f) for f in files)]:
            with contextlib.suppress(OSError):
                os.chown(path, owner.st_uid, owner.st_gid)


def _exit_on_signal(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


if __name__ == "__main__":
    sys.exit(main())
