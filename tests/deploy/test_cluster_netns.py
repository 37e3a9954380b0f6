"""``tde experiment --cluster`` across hosts: a Dask scheduler and two workers, each in its
own network namespace (deploy/netns.py), the experiment run from the scheduler's host; the
outputs are byte for byte those of the local run. Needs root (skips with the reason
elsewhere, fails under CI=true: the ``netns_ok`` fixture of tests/netns_helpers.py)."""

from __future__ import annotations

import sys
import textwrap

import pytest

from deploy.netns import EmulatedNetwork
from tests import netns_helpers
from tests.sim.test_cluster import (
    EXPERIMENT,
    quiet,
    same_outputs,
    scheduler_argv,
    tde,
    worker_argv,
)

pytestmark = [pytest.mark.system, pytest.mark.netns]

netns_ok = netns_helpers.netns_ok  # the shared fixture (pytest finds fixtures by name)

PORT = 8786
WAIT_WORKERS = textwrap.dedent("""
    import sys
    from distributed import Client
    with Client(sys.argv[1], timeout=20) as c:
        c.wait_for_workers(2, timeout=60)
        print(" ".join(sorted(c.scheduler_info(n_workers=-1)["workers"])))
""")


@pytest.mark.timeout(180)
def test_a_scheduler_and_two_workers_on_three_hosts(netns_ok, tmp_path) -> None:
    local = tde(*EXPERIMENT, "--workers", "1", "--out", str(tmp_path / "local"))
    assert local.returncode == 0, local.stderr
    with EmulatedNetwork("tdedask", hosts=("sched", "wa", "wb")) as net:
        address = f"tcp://{net.address('sched')}:{PORT}"
        net.run("sched", scheduler_argv(net.address("sched"), PORT), **quiet())
        for host in ("wa", "wb"):
            net.run(host, worker_argv(address, host, net.address(host)), **quiet())
        joined = net.call("sched", [sys.executable, "-c", WAIT_WORKERS, address], timeout=90)
        workers = joined.stdout.split()
        assert sorted(w.split("//")[1].rsplit(":", 1)[0] for w in workers) == sorted(
            [net.address("wa"), net.address("wb")]), joined.stdout
        res = net.call("sched", [sys.executable, "-m", "deploy.main", *EXPERIMENT, "--cluster",
                                 address, "--out", str(tmp_path / "cluster")],
                       timeout=120, check=False)
        assert res.returncode == 0, res.stderr
    same_outputs(tmp_path / "local", tmp_path / "cluster")
