"""Drive the oversight view in a real browser (Playwright): the browser tests and the screenshot script use it."""

from __future__ import annotations

import os
import re
import time

from playwright.sync_api import Browser, Page, Playwright

from tests.support.waiting import wait_until  # noqa: F401 -- the browser tests' way to wait

CHROMIUM = os.environ.get("MBHI_CHROMIUM", "/usr/bin/chromium")
"""Debian's Chromium (no Playwright browser download); ``$MBHI_CHROMIUM`` names another."""
CHROMIUM_ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def launch_chromium(playwright: Playwright) -> Browser:
    """Headless Chromium with the flags that work on these machines (software WebGL)."""
    return playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)


def wait_visible(locator, timeout: float = 30.0):
    """Poll until ``locator`` is visible (Playwright's own ``wait_for`` misses viser's re-rendered
    panel here); returns the locator."""
    wait_until(locator.is_visible, timeout, what=f"{locator} to be visible")
    return locator


def click(locator) -> None:
    """Click once ``locator`` is visible. ``force``: Playwright's wait for a "stable" element spans
    animation frames, which a software-rendered WebGL page under load delivers slowly (seconds)."""
    wait_visible(locator).click(force=True)


def open_view(page: Page, port: int) -> None:
    """Load the view and wait for its websocket."""
    page.goto(f"http://localhost:{port}")
    page.wait_for_function("() => !document.body.innerText.includes('Connecting...')", timeout=30_000)


def gui_input(page: Page, label: str, exact: bool = False):
    """The ``<input>`` in the viser GUI row labelled ``label`` (``exact``: labelled exactly so, not a
    label that contains it)."""
    text = re.compile(f"^{re.escape(label)}$") if exact else label
    row = page.locator("label", has_text=text).locator("xpath=ancestor::div[contains(@class, 'Flex-root')][1]")
    return row.locator("input:not([type='hidden'])")


def choose_option(page: Page, label: str, option: str) -> None:
    """Open the dropdown labelled ``label`` and pick ``option``, as a user does."""
    click(gui_input(page, label).first)
    click(page.get_by_role("option", name=option, exact=True))


SCENE_NODE_NAMES = """() => {
    const m = window.__viserMutable;
    return m && m.nodeRefFromName ? Object.keys(m.nodeRefFromName).filter(k => m.nodeRefFromName[k] != null) : [];
}"""


def scene_node_names(page: Page) -> list[str]:
    """The names of the nodes in the browser's own scene tree (viser's client state)."""
    return page.evaluate(SCENE_NODE_NAMES)


def sign_in(page: Page, view, token: str, user_name: str):
    """Paste the token into the Token field, as a user does (a whole token signs in by itself, without
    the Sign in button); returns the server-side ClientView of ``user_name`` once its first episode is
    loaded, and checks that the panel was built once."""
    button = wait_visible(page.get_by_role("button", name="Sign in"))

    def signed_in():
        for cv in view._snapshot():
            user = cv.session.user
            if user is not None and user.name == user_name and cv.stage is not None:
                return cv
        return None

    # Should the pasted token not have reached the server (the panel still shows the Sign in button
    # after a while on a loaded machine), paste it again: cleared first, so that the field changes.
    deadline = time.monotonic() + 60
    while True:
        gui_input(page, "Token").fill(token)
        try:
            cv = wait_until(signed_in, timeout=5, what=f"{user_name} to sign in")
            break
        except AssertionError:
            if not button.is_visible():  # signed in, the first episode still loading
                cv = wait_until(signed_in, timeout=max(1.0, deadline - time.monotonic()), what=f"{user_name} to sign in")
                break
            if time.monotonic() > deadline:
                raise
            gui_input(page, "Token").fill("")
    play = wait_visible(page.get_by_role("button", name="Play", exact=True))
    assert play.count() == 1, f"{play.count()} Play buttons: the signed-in panel was built more than once"
    return cv


def focus_canvas(page: Page) -> None:
    """Give the 3D canvas keyboard focus (hotkeys are read there)."""
    page.locator("canvas[data-engine]").first.click(position={"x": 40, "y": 300}, force=True)
