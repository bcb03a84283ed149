"""The HTML replay in a real headless browser (Debian's chromium via selenium).

Skips, saying why, only when chromium/chromedriver or selenium is missing locally; CI
installs them (scripts/install_browser.sh, the dev extra).
"""

from __future__ import annotations

import shutil
import time

import pytest

from agvmarl.experiments import replay, sources

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None or DRIVER is None,
    reason="chromium/chromedriver not installed (run scripts/install_browser.sh)",
)


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    webdriver = pytest.importorskip(
        "selenium.webdriver", reason="selenium not installed (pip install -e '.[dev]')"
    )
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    profile = tmp_path_factory.mktemp("chromium-profile")
    for flag in (
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        f"--user-data-dir={profile}",
        "--window-size=1200,900",
    ):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(executable_path=DRIVER), options=options)
    driver.set_page_load_timeout(60)
    yield driver
    driver.quit()


def _wait(predicate, timeout=20.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError("timed out waiting in the browser")


def test_replay_page_plays_and_seeks(browser, tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    rec = replay.record(sources.from_random("small", seed=0), seed=1, steps=60)
    page = replay.write_html(rec, tmp_path / "replay.html")
    browser.get(page.resolve().as_uri())
    frame = browser.find_element(By.ID, "frame")
    _wait(lambda: frame.get_attribute("data-frame") == "0")
    assert browser.find_element(By.ID, "title").text == "random"

    browser.find_element(By.ID, "play").click()
    _wait(lambda: int(frame.get_attribute("data-frame")) > 0)  # playing advances frames
    assert browser.find_element(By.ID, "play").text == "Pause"
    browser.find_element(By.ID, "play").click()  # pause
    paused_at = int(frame.get_attribute("data-frame"))
    browser.find_element(By.ID, "next").click()
    assert int(frame.get_attribute("data-frame")) == paused_at + 1

    slider = browser.find_element(By.ID, "slider")
    slider.send_keys(Keys.END)  # the range input jumps to its last value
    _wait(lambda: frame.get_attribute("data-frame") == "60")
    assert frame.text == "frame 60 / 60"
    step_cell = browser.find_element(By.CSS_SELECTOR, "#metrics tr td.v")
    assert step_cell.text == "60 / 60"

    errors = [e for e in browser.get_log("browser") if e["level"] in ("SEVERE", "ERROR")]
    assert errors == [], errors
