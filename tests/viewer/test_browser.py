"""The viewer's page in a real headless browser (Debian's chromium, driven by selenium):
it loads, its round counter and canvases change while a mission of real processes runs,
it ends with the Actor's summary, and a screenshot is saved (tmp_path/viewer.png)."""

from __future__ import annotations

import json
import re
import shutil
import time
from pathlib import Path

import pytest

from sim.viewer.process import start_viewer
from tests.runtime.launch_helpers import (
    PACED_LINK,
    cleanup,
    mission_file,
    start_actor,
    start_sensor_proc,
)

pytestmark = [pytest.mark.zenoh, pytest.mark.system, pytest.mark.slow]

webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed "
                                "(the test extra has it)")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver") or (
    "/usr/lib/chromium/chromedriver" if Path("/usr/lib/chromium/chromedriver").exists()
    else None)
if CHROMIUM is None or CHROMEDRIVER is None:
    pytest.skip("no chromium/chromedriver (apt-get install -y chromium chromium-driver; "
                "make test does it as root)", allow_module_level=True)

CANVASES = ("map", "xhat", "unc", "timing")


def browser():
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--window-size=1400,1120", "--no-first-run"):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(options=opts, service=Service(executable_path=CHROMEDRIVER))


def until(what: str, check, timeout: float):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"the page never showed {what}")


def page_round(driver) -> int | None:
    m = re.match(r"round (\d+)", driver.find_element("id", "round").text)
    return int(m.group(1)) if m else None


def pictures(driver) -> dict[str, str]:
    return driver.execute_script(
        "return Object.fromEntries(arguments[0].map(id => "
        "[id, document.getElementById(id).toDataURL()]))", list(CANVASES))


def test_the_page_follows_a_mission_in_a_real_browser(tmp_path) -> None:
    margs = mission_file(tmp_path, "[mission]\nsensors = 3\n[params]\nT = 15\n" + PACED_LINK
                         + "bits_per_round = 400\nfit_templates = true\n")
    with cleanup() as procs, open(tmp_path / "view.log", "ab") as vlog:
        _actor, port = start_actor(procs, tmp_path, margs)
        with start_viewer([f"tcp/127.0.0.1:{port}"], config=margs[1], stderr=vlog) as viewer:
            driver = browser()
            try:
                driver.get(viewer.url)
                assert driver.title == "tde view"
                blank = pictures(driver)
                for sid in (1, 2, 3):
                    start_sensor_proc(procs, tmp_path, margs, sid, port)
                r1 = until("a round", lambda: page_round(driver), 120)
                maps1 = driver.execute_script("return window.tdeView.mapsUpdates")
                first = pictures(driver)
                until("three more rounds and new maps", lambda: (page_round(driver) or 0) >= r1 + 3
                      and driver.execute_script("return window.tdeView.mapsUpdates") > maps1,
                      120)
                later = pictures(driver)
                driver.save_screenshot(str(tmp_path / "viewer-running.png"))
                for name in CANVASES:
                    assert blank[name] != first[name] != later[name], name
                status = until("the end", lambda: "mission ended" in (
                    text := driver.find_element("id", "status").text) and text, 240)
                time.sleep(1.0)  # the last maps
                shot = tmp_path / "viewer.png"
                driver.save_screenshot(str(shot))
                errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
                events = driver.find_element("id", "events").text
                links = driver.find_element("id", "links").text
            finally:
                driver.quit()
    summary = json.loads((tmp_path / "actor" / "summary.json").read_text())
    assert f"cost {summary['cost']:.3f}, {summary['steps']} steps, " \
           f"{summary['bits_total']} bits" in status
    assert "goal reached" in status
    assert errors == []
    assert events.count("present at the start") == 3
    assert "budget 400 bit/round, 400 bit/s" in links
    png = shot.read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
