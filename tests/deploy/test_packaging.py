"""What an installed tde (a wheel, the container image) must carry besides the code."""

from __future__ import annotations

import fnmatch
import tempfile
import tomllib
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_every_shipped_config_is_package_data() -> None:
    """A non-editable install has only the package data: every json5 file and the
    example mission under deploy/ must match a package-data glob (the --netns link
    budget loads deploy/actor.json5 from the installed package)."""
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"]["deploy"]
    files = [p.relative_to(ROOT / "deploy").as_posix()
             for p in (ROOT / "deploy").rglob("*") if p.suffix == ".json5"]
    files.append("mission.toml")
    assert "actor.json5" in files
    missing = [f for f in files if not any(fnmatch.fnmatch(f, g) for g in globs)]
    assert not missing, f"not package data: {missing}"


def test_the_image_copies_the_deploy_configs_but_no_keys() -> None:
    copies = [line.split()[1:-1] for line in (ROOT / "deploy" / "Containerfile").read_text()
              .splitlines() if line.startswith("COPY ")]
    sources = [s for c in copies for s in c]
    assert "deploy/*.json5" in sources and "deploy/security/*.json5" in sources
    assert not any("tls" in s for s in sources)  # certificates and keys are mounted


def test_a_refused_netns_link_budget_leaves_no_temporary_folder(monkeypatch) -> None:
    import deploy.netns_system as system
    from common.grid import GridMap
    from common.params import Params
    from deploy.netns import NetnsUnavailableError
    from sim.link_budget import LinkSetup
    from sim.link_budget_netns import netns_episode

    monkeypatch.setattr(system.os, "geteuid", lambda: 1000)
    before = set(Path(tempfile.gettempdir()).glob("tde-lb-*"))
    with pytest.raises(NetnsUnavailableError, match="root"):
        netns_episode(GridMap(np.zeros((16, 16))), Params(), [(3, 3)], LinkSetup(rate_kbps=8))
    assert set(Path(tempfile.gettempdir()).glob("tde-lb-*")) == before


@pytest.mark.parametrize("unit", ["tde-actor.service", "tde-sensor@.service"])
def test_units_give_matplotlib_a_writable_cache(unit) -> None:
    """Under ProtectSystem=strict the home folder is read-only: matplotlib must cache in the
    unit's private /tmp, or every start logs cache warnings."""
    lines = (ROOT / "deploy" / "systemd" / unit).read_text().splitlines()
    env = " ".join(line.split("=", 1)[1] for line in lines if line.startswith("Environment="))
    assert "ProtectSystem=strict" in lines and "PrivateTmp=yes" in lines
    assert "MPLCONFIGDIR=/tmp/" in env and "MPLBACKEND=Agg" in env
