"""The link-budget experiment (sim/link_budget.py): the bus model and the CLI.

Checks: an unlimited link is exactly sim.episode.run_episode; a hand-worked token
bucket sequence gives on-time, late and dropped payloads; a link that can carry
nothing leaves the Actor uninformed (r_cost = 1 exactly, r_bits = 0); counts add up;
``tde experiment link-budget --json`` has the documented keys and writes its files;
one --netns smoke run (root).
"""

from __future__ import annotations

import json
import os

import pytest

from common.methods import method
from common.mission import Mission
from common.transport.link_model import LinkBudget, TokenBucketLink
from common.world import episode_starts
from sim.episode import run_episode
from sim.link_budget import LinkSetup, payload_on_time, run_link_budget, run_link_episode

SMALL = ["--map-size", "32", "--start", "3,14", "--goal", "22,25", "--set", "T=6"]


@pytest.fixture(scope="module")
def small():
    m = Mission(map_size=(32, 32)).override(sets=("T=6", "start=[3, 14]", "goal=[22, 25]",
                                                  "ell=10"))
    starts = episode_starts(0, 0, 3, m.grid, m.params)
    return m.grid, m.params, starts


def test_an_unlimited_link_is_the_plain_episode(small) -> None:
    grid, params, starts = small
    ep = run_link_episode(grid, params, starts, LinkSetup(None))
    ref = run_episode(grid, params, method("tde"), starts)
    assert (ep.cost, ep.steps, ep.bits, ep.reached_goal) == (
        ref.cost, ref.steps, ref.bits_total, ref.reached_goal)
    assert ep.on_time == 3 * (params.T + 1) and ep.late == ep.dropped == 0
    assert ep.offered_bits == 8 * ref.uplink_bytes


def test_hand_worked_bucket_on_time_late_dropped() -> None:
    """rate 1000 bit/s, bucket 200 bits, 0.1 s rounds, deadline 10 ms, queue 60 ms."""
    setup = LinkSetup(1.0, round_s=0.1, deadline_s=0.01, max_delay_s=0.06)
    link = TokenBucketLink(LinkBudget(rate_bps=1000, burst_bits=200, max_delay_s=0.06))
    counts = {"offered_bits": 0, "on_time": 0, "late": 0, "dropped": 0}
    nbytes = 150 // 8 + 1  # 19 B = 152 bits
    got = [payload_on_time(link, nbytes, t, setup, counts) for t in range(4)]
    # t=0: 200 tokens, leaves at once. t=1 (0.1 s): 48 + 100 = 148 < 152: leaves at
    # 0.104 s, 4 ms late < 10 ms: on time. t=2 (0.2 s): 0 + 96 = 96: waits 56 ms > 10 ms:
    # late (queued). t=3 (0.3 s): 0 tokens at 0.256 s, 44 at 0.3 s: waits 108 ms > 60 ms:
    # dropped.
    assert got == [True, True, False, False]
    assert counts == {"offered_bits": 4 * 152, "on_time": 2, "late": 1, "dropped": 1}
    assert LinkSetup(None).budget() is None


def test_a_link_that_carries_nothing_leaves_the_actor_uninformed(small) -> None:
    grid, params, _starts = small
    # bucket = max(64 bits, 0.001 kbit/s x 0.1 s): smaller than any payload: all dropped
    _rows, s = run_link_budget(grid, params, [0.001], sims=1, seed=0)
    (r,) = s["rates"]
    uninformed = run_episode(grid, params, method("uninformed")).cost
    assert r["r_cost"] == pytest.approx(1.0, abs=1e-12) and s["c_max"] == uninformed
    assert r["r_bits"] == 0.0 and r["on_time_payloads"] == 0 and r["late_payloads"] == 0
    assert r["dropped_payloads"] == 3 * (params.T + 1)
    assert s["unlimited"]["r_bits"] == 1.0


def test_counts_add_up_and_a_slower_link_carries_no_more(small) -> None:
    grid, params, starts = small
    eps = [run_link_episode(grid, params, starts, LinkSetup(rate)) for rate in (1, 2, 64)]
    for ep in eps:
        assert ep.on_time + ep.late + ep.dropped == 3 * ep.rounds
    assert eps[0].offered_bits > 0 and eps[-1].late == eps[-1].dropped == 0


def test_cli_json_and_files(tmp_path, capsys) -> None:
    from deploy.main import main

    out = tmp_path / "lb"
    assert main(["experiment", "link-budget", "--rates", "2,64", "--sims", "1", *SMALL,
                 "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [r["rate_kbps"] for r in s["rates"]] == [2, 64] and s["model"] == "bus"
    for r in s["rates"]:
        for key in ("rate_kbps", "r_cost", "r_bits", "late_payloads", "dropped_payloads",
                    "late_per_round", "dropped_per_round"):
            assert key in r, key
    assert s["rates"][1]["r_bits"] == 1.0  # 64 kbit/s carries every payload of this map
    for name in ("episodes.csv", "rates.csv", "summary.json"):
        assert (out / name).stat().st_size > 50
    assert (out / "link_budget.png").read_bytes()[:4] == b"\x89PNG"


def test_cli_rejects_bad_rates(capsys) -> None:
    from deploy.main import main

    with pytest.raises(SystemExit):
        main(["experiment", "link-budget", "--rates", "0,x"])
    assert "rates" in capsys.readouterr().err


@pytest.mark.system
@pytest.mark.zenoh
@pytest.mark.netns
@pytest.mark.timeout(120)
def test_netns_smoke_one_sim_one_rate(tmp_path, capsys) -> None:
    from deploy import netns
    from deploy.main import main

    try:
        netns.check_support(probe=True)
    except netns.NetnsUnavailableError as e:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI must run the netns tests: {e}")
        pytest.skip(str(e))
    assert main(["experiment", "link-budget", "--netns", "--rates", "8", "--sims", "1",
                 *SMALL, "--deadline-s", "2", "--out", str(tmp_path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    (r,) = s["rates"]
    assert s["model"] == "netns" and r["rate_kbps"] == 8
    assert r["on_time_payloads"] + r["late_payloads"] + r["dropped_payloads"] == 3 * 7
    assert s["unlimited"]["late_payloads"] == 0 and s["unlimited"]["r_bits"] == 1.0


@pytest.mark.parametrize(("flag", "value", "needle"), [
    ("--rates", "nan", "finite and > 0"), ("--rates", "inf", "finite and > 0"),
    ("--rates", "2,2", "distinct"), ("--round-s", "inf", "finite number > 0"),
    ("--deadline-s", "0", "finite number > 0"),
])
def test_bad_link_budget_flags_are_refused_by_the_parser(capsys, flag, value, needle) -> None:
    from deploy.main import main

    with pytest.raises(SystemExit) as e:
        main(["experiment", "link-budget", f"{flag}={value}"])
    assert e.value.code == 2 and needle in capsys.readouterr().err
