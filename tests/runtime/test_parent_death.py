"""sim/parent_death.py: a child started with die_with_parent() dies with its parent.

The child here watches nothing itself (a plain sleep), so only the kernel's parent-death
signal can stop it once its parent is SIGKILLed. ``tde launch`` starts the Actor, Sensors
and vehicles this way (the SIGKILLed-launcher test in test_launch_processes.py).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from sim.parent_death import die_with_parent
from tests.runtime.launch_helpers import ROOT, alive

PARENT = """
import subprocess, sys, time
from sim.parent_death import die_with_parent
child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"],
                         preexec_fn=die_with_parent() if sys.argv[1] == "1" else None)
print(child.pid, flush=True)
time.sleep(120)
"""


def grandchild_after_parent_killed(with_parent: bool) -> tuple[int, bool]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    parent = subprocess.Popen([sys.executable, "-c", PARENT, "1" if with_parent else "0"],
                              stdout=subprocess.PIPE, text=True, env=env)
    child = int(parent.stdout.readline())
    parent.send_signal(signal.SIGKILL)
    parent.wait(10)
    deadline = time.monotonic() + 5
    while alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    survived = alive(child)
    if survived:
        os.kill(child, signal.SIGKILL)
    return child, survived


@pytest.mark.skipif(die_with_parent() is None, reason="Linux only")
@pytest.mark.timeout(60)
def test_a_child_dies_with_its_sigkilled_parent_and_only_with_the_signal() -> None:
    assert grandchild_after_parent_killed(True)[1] is False
    assert grandchild_after_parent_killed(False)[1] is True  # without it: left behind
