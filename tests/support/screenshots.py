"""Make the README's screenshots of the oversight view in a real headless Chromium.

    python -m tests.support.screenshots --out docs/img

writes ``labeling.png`` (an episode part-labelled through the hotkeys: the timeline's red flag and
green safe run, the trail, the queue and progress), ``interception.png`` (the scripted PuckWorld
interception of :mod:`tests.support.scenario`: real trajectory, imagined rollouts coloured by risk, MPC
plan, the risk plot) and ``catastrophe.png`` (the scripted model miss of the same run: the real
trajectory, the window's imagined rollouts, the catastrophic step, the cause in words and the plot of
the window's checks). Everything runs on a throw-away SQLite file seeded through the service layer.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from playwright.sync_api import sync_playwright

from labeling_ui import start_view
from tests.support.browser import click, focus_canvas, launch_chromium, open_view, sign_in, wait_until
from tests.support.scenario import (
    queue_scripted_run,
    seed_labelling_project,
    store_scripted_catastrophe,
    store_scripted_interception,
)
from server.db import Database

VIEWPORT = {"width": 1600, "height": 900}


def _settle(page, seconds: float = 1.5) -> None:
    """Let the notifications close and the software renderer catch up."""
    page.evaluate("() => document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())")
    time.sleep(seconds)


def _step_to(page, cv, frame: int) -> None:
    """Press J / L until the playback shows ``frame`` (one key at a time, each waited for)."""
    while cv.playback.frame != frame:
        before = cv.playback.frame
        page.keyboard.press("l" if before < frame else "j")
        wait_until(lambda: cv.playback.frame != before, timeout=30.0, what=f"a step from t={before}")


def _look_closer(cv, point, factor: float = 0.5) -> None:
    """Move the client's camera toward ``point`` along the scene description's viewing direction."""
    cam = cv.stage.model.description["camera"]
    offset = np.subtract(cam["position"], cam["look_at"])
    cv.client.camera.look_at = tuple(point)
    cv.client.camera.position = tuple(np.asarray(point) + factor * offset)


def make_screenshots(out_dir: Path) -> list[Path]:
    """Write ``labeling.png``, ``interception.png`` and ``catastrophe.png`` to ``out_dir``; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        database = Database(f"sqlite:///{Path(tmp) / 'mbhi.db'}")
        database.upgrade()
        seeded = seed_labelling_project(database, n_episodes=2, length=90, seed=21)
        sink = queue_scripted_run(database, seeded.user, seeded.project_id, Path(tmp))
        store_scripted_interception(sink)
        store_scripted_catastrophe(sink)
        view = start_view(database, 0, Path(tmp))
        try:
            with sync_playwright() as p:
                browser = launch_chromium(p)
                page = browser.new_context(viewport=VIEWPORT).new_page()
                open_view(page, view.port)
                cv = sign_in(page, view, seeded.token, "alice")
                focus_canvas(page)
                # Label through the hotkeys as an overseer would: a few safe steps, a flag, then play on.
                _step_to(page, cv, 40)
                page.keyboard.press("c")
                wait_until(lambda: cv.session.current.labels[40] is True, what="the flag")
                for t in range(0, 32):
                    cv.session.flag(t, False)  # a safe run before it, through the same session as "V"
                cv.refresh_progress()
                _step_to(page, cv, 63)
                _settle(page)
                labeling = out_dir / "labeling.png"
                page.screenshot(path=str(labeling))

                click(page.get_by_role("tab", name="Interceptions"))
                click(page.get_by_role("button", name="Open replay"))
                replay = wait_until(lambda: cv.replay, what="the replay")
                focus_canvas(page)
                _step_to(page, cv, replay.data.t_index + 6)
                page.locator(".js-plotly-plot").first.scroll_into_view_if_needed()
                _settle(page, 2.5)
                interception = out_dir / "interception.png"
                page.screenshot(path=str(interception))

                click(page.get_by_role("tab", name="Catastrophes"))
                click(page.get_by_role("button", name="Replay catastrophe"))
                catastrophe_replay = wait_until(
                    lambda: cv.replay is not replay and cv.replay, what="the catastrophe replay"
                )
                focus_canvas(page)
                _step_to(page, cv, catastrophe_replay.data.t_index - 2)  # a check that cleared the corner
                data = catastrophe_replay.data
                _look_closer(cv, catastrophe_replay.lift(data.real_states[data.t_index + 1]))
                page.locator(".js-plotly-plot").last.scroll_into_view_if_needed()
                _settle(page, 2.5)
                catastrophe = out_dir / "catastrophe.png"
                page.screenshot(path=str(catastrophe))
                browser.close()
        finally:
            view.stop()
            database.dispose()
    return [labeling, interception, catastrophe]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/img"), help="folder for the PNG files")
    args = parser.parse_args()
    for path in make_screenshots(args.out):
        print(path)


if __name__ == "__main__":
    main()
