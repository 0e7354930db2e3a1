"""Fixtures of the oversight view's tests: a real SQLite file (upgraded) seeded through the service
layer, the view on a free port, and a real headless Chromium driven by Playwright (no browser
download: Debian's /usr/bin/chromium with the flags that work on these machines)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.support.browser import CHROMIUM, launch_chromium
from tests.support.scenario import Seeded, seed_labelling_project
from server.db import Database


@pytest.fixture
def seeded(tmp_path) -> Seeded:
    database = Database(f"sqlite:///{tmp_path / 'mbhi.db'}")
    database.upgrade()
    yield seed_labelling_project(database, n_episodes=3)
    database.dispose()


@pytest.fixture
def view(seeded, tmp_path):
    from labeling_ui import start_view

    v = start_view(seeded.database, 0, tmp_path)
    yield v
    v.stop()


@pytest.fixture(scope="session")
def browser():
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no Chromium at {CHROMIUM}")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch_chromium(p)
        yield b
        b.close()


@pytest.fixture
def page(browser):
    context = browser.new_context(viewport={"width": 900, "height": 640})
    pg = context.new_page()
    yield pg
    context.close()


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    """Keep a screenshot of the page of a failed browser test (in the test's tmp_path)."""
    outcome = yield
    report = outcome.get_result()
    if report.when == "call" and report.failed and "page" in item.funcargs and "tmp_path" in item.funcargs:
        path = item.funcargs["tmp_path"] / "failure.png"
        item.funcargs["page"].screenshot(path=str(path))
        report.sections.append(("browser", f"screenshot of the failure: {path}"))
