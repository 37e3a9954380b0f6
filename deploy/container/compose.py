"""The compose mission: deploy/compose.yaml as users run it, with throwaway certificates.

The compose file is used unchanged; three variables point it at this run's image,
certificates and results folder (TDE_IMAGE, TDE_TLS, TDE_RUNS). podman-compose runs
inside the test's network namespace, so its bridge, the published port 7447 and
netavark's firewall rules never touch the host's network.
"""

from __future__ import annotations

import os
from pathlib import Path

from deploy.container.engine import CommandError, run
from deploy.container.errors import Failure
from deploy.container.missions import IMAGE_UID, Setup, finish

SERVICES = ("actor", "sensor-1", "sensor-2", "sensor-3")


def make_certs(root: Path, tls: Path) -> None:
    """A CA and the four certificates with the shipped script; the keys owned by the image's
    user, as docs/deployment.md tells users to do (they are mounted read-only, mode 0600)."""
    try:
        run(["bash", str(root / "deploy/tls/make_certs.sh"), "-d", "2", str(tls),
             *SERVICES], timeout=120)
    except CommandError as e:
        raise Failure(f"deploy/tls/make_certs.sh failed: {e}") from e
    for key in tls.glob("*.key"):
        os.chown(key, IMAGE_UID, -1)


def compose_mission(setup: Setup, tls: Path) -> dict:
    """``podman-compose up -d`` of the Actor and 3 Sensors; returns the Actor's summary."""
    engine = setup.engine
    project = f"{engine.prefix}-compose"
    results = setup.results_dir("compose")
    env = engine.env(TDE_IMAGE=setup.image, TDE_TLS=str(tls), TDE_RUNS=str(results))
    compose = ["podman-compose", "--no-ansi", "-p", project, "-f",
               str(setup.root / "deploy/compose.yaml")]
    log = setup.out / "logs" / "compose.log"
    log.parent.mkdir(exist_ok=True)
    try:
        run(engine.in_netns([*compose, "up", "-d", "--no-build"]), env=env, timeout=300,
            log=log)
    except CommandError as e:
        raise Failure(f"podman-compose up failed: {e}") from e
    names = [f"{project}_{service}_1" for service in SERVICES]
    summary = finish(setup, "compose", names[0], names[1:])
    try:
        run(engine.in_netns([*compose, "down", "-t", "5"]), env=env, timeout=120, log=log)
    except CommandError as e:
        raise Failure(f"podman-compose down failed: {e}") from e
    return summary
