"""Make the README's screenshots of the oversight view from the demo's real MBHI run, in a real headless Chromium.

    python -m tests.support.screenshots --out docs/img [--data-dir DIR]

runs the demo of ``mbhi serve --demo`` to its end (:mod:`tests.support.demo_run`: the labelling
project's episodes, the oracle project's episodes and Blocker, its MBHI run of 4,000 steps; a few
minutes on two cores) in ``DIR`` (kept, so that a second call with the same ``DIR`` only shoots; the
data folder of an ``mbhi serve --demo`` whose run has finished does as well; default: a temporary
folder), then opens the view on a copy of its database (the labels the pictures give go to the copy)
and writes

- ``labeling.png``: the first episode of the demo's labelling project that has a catastrophe, labelled
  through the hotkeys as an overseer does: ``L`` to the step where the puck meets the obstacle (the
  env's explicit-constraint oracle finds it for the script), ``C`` to flag it, ``V`` for the rest safe;
- ``interception.png``: the run's interception that :func:`tests.support.run_picks.pick_interception`
  chooses, replayed: the real trajectory, each transition member's imagined rollout coloured by the
  Blocker's risk, the MPC plan, the risk plot;
- ``catastrophe.png``: the run's catastrophe that :func:`tests.support.run_picks.pick_catastrophe`
  chooses, replayed at its window's oldest check: the real trajectory, that check's imagined rollouts,
  the catastrophic step, its cause (``core.safety.attribution``) in words, the plot of the window's checks.
"""

from __future__ import annotations

import argparse
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

import gymnasium
import numpy as np
from playwright.sync_api import Page, sync_playwright

from labeling_ui import start_view
from labeling_ui.catastrophe_replay import CatastropheData, CatastropheScene
from labeling_ui.replay import ReplayData, ReplayScene
from labeling_ui.sources import ReviewSource
from server.db import Database
from server.services.demo import LABEL_PROJECT, ORACLE_PROJECT
from tests.support.browser import (
    choose_option, click, focus_canvas, gui_input, launch_chromium, open_view, sign_in, wait_until,
)
from tests.support.demo_run import FinishedDemo, finished_demo
from tests.support.run_picks import earliest_check, pick_catastrophe, pick_interception

VIEWPORT = {"width": 1600, "height": 1000}
MAX_EPISODES_LOOKED_AT = 30
PLAYWRIGHT_TIMEOUT_MS = 180_000
"""Software WebGL on a loaded machine answers a click in minutes at worst, not Playwright's 30 s."""


def _settle(page: Page, seconds: float = 1.5) -> None:
    """Let the notifications close and the software renderer catch up."""
    page.evaluate("() => document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())")
    time.sleep(seconds)


def _go_to(page: Page, cv, frame: int) -> None:
    """Type ``frame`` into the playback's ``t`` field, as a person jumping to a step does."""
    field = gui_input(page, "t", exact=True).last
    field.fill(str(frame))
    field.press("Enter")
    wait_until(lambda: cv.playback.frame == frame, timeout=120.0, what=f"the playback at t={frame}")


def _look_from_approach(cv, replay, data: CatastropheData, frame: int, factor: float = 0.45, back: int = 8) -> None:
    """Point the camera between the puck at ``frame`` and the catastrophe's step, from the side the puck
    came from (so that the obstacle it met does not hide the way there), ``factor`` times the scene's own
    viewing distance."""
    cam = cv.stage.model.description["camera"]
    offset = np.subtract(cam["position"], cam["look_at"])
    target = replay.lift((data.real_states[frame] + data.real_states[data.t_index + 1]) / 2)
    came_from = replay.lift(data.real_states[max(0, frame - back)])
    direction = np.asarray(came_from[:2] - target[:2], dtype=np.float64)
    direction /= max(np.linalg.norm(direction), 1e-9)
    position = target + factor * np.concatenate([np.linalg.norm(offset[:2]) * direction, offset[2:]])
    cv.client.camera.position = tuple(position)
    cv.client.camera.look_at = tuple(target)  # after the position: viser's position moves look_at with it


def _say(started: float, what: str) -> None:
    """A progress line on stderr: the run and the browser take minutes on a loaded machine."""
    print(f"[{time.monotonic() - started:5.0f} s] {what}", file=sys.stderr, flush=True)


def _oracle_catastrophes(env, loaded) -> list[int]:
    """The steps of the loaded episode that the env's explicit-constraint oracle calls catastrophic."""
    def arrays(tr):
        return (np.asarray(tr.s, np.float32), np.asarray(tr.a, np.float32), np.asarray(tr.s_next, np.float32))

    return [t for t, tr in enumerate(loaded.episode.transitions) if env.is_catastrophe(*arrays(tr))]


def _label_until_a_catastrophe(page: Page, cv, env_id: str) -> int:
    """Label the queue's episodes through the hotkeys (``V`` for a safe one, then ``N``) until one has a
    catastrophe: go to it (the ``t`` field), flag it (``C``) and mark the rest safe (``V``). Returns its step."""
    env = gymnasium.make(env_id).unwrapped
    for _ in range(MAX_EPISODES_LOOKED_AT):
        loaded = cv.session.current
        steps = _oracle_catastrophes(env, loaded)
        if steps:
            _go_to(page, cv, steps[0])
            focus_canvas(page)
            page.keyboard.press("c")
            wait_until(lambda: loaded.labels[steps[0]] is True, what="the flag")
            page.keyboard.press("v")
            wait_until(lambda: None not in loaded.labels, what="the rest marked safe")
            return steps[0]
        focus_canvas(page)
        page.keyboard.press("v")
        wait_until(lambda: None not in loaded.labels, what="the safe episode")
        page.keyboard.press("n")
        wait_until(lambda: cv.session.current is not loaded, what="the next episode")
    raise LookupError(f"none of the first {MAX_EPISODES_LOOKED_AT} episodes of the labelling project has a catastrophe")


def _option(options, record_id: int) -> str:
    """The dropdown option that names record ``#record_id``."""
    return next(o for o in options if o.startswith(f"#{record_id} "))


def _replay_of(cv, scene_class: type, id_name: str, record_id: int):
    """The client's open replay if it is a ``scene_class`` of record ``record_id``, else None."""
    replay = cv.replay
    return replay if isinstance(replay, scene_class) and getattr(replay.data, id_name) == record_id else None


def _copy_database(demo: FinishedDemo, folder: Path) -> Database:
    """A copy of the demo's SQLite database in ``folder`` (SQLite's online backup)."""
    copy = folder / "mbhi.db"
    with sqlite3.connect(demo.data_dir / "mbhi.db") as source, sqlite3.connect(copy) as target:
        source.backup(target)
    return Database(f"sqlite:///{copy}")


def _shoot_labelling(page: Page, cv, seed, env_id: str, path: Path) -> None:
    if cv.session.project_id != seed.label_project_id:  # signing in opens the first project: the demo's is
        choose_option(page, "Project", f"{seed.label_project_id}: {LABEL_PROJECT}")
    wait_until(lambda: cv.session.project_id == seed.label_project_id, what="the labelling project")
    _label_until_a_catastrophe(page, cv, env_id)
    _settle(page)
    page.screenshot(path=str(path))


def _shoot_interception(page: Page, cv, seed, run_id: int, interception: ReplayData, path: Path) -> None:
    choose_option(page, "Project", f"{seed.oracle_project_id}: {ORACLE_PROJECT}")
    wait_until(lambda: run_id in cv.run_ids, what=f"run {run_id} listed")
    click(page.get_by_role("tab", name="Interceptions"))
    choose_option(page, "Interception", _option(cv.interception_dropdown.options, interception.interception_id))
    click(page.get_by_role("button", name="Open replay"))
    wait_until(
        lambda: _replay_of(cv, ReplayScene, "interception_id", interception.interception_id),
        what=f"the replay of interception {interception.interception_id}",
    )
    _go_to(page, cv, interception.t_index)
    page.locator(".js-plotly-plot").first.scroll_into_view_if_needed()
    _settle(page, 2.5)
    page.screenshot(path=str(path))


def _shoot_catastrophe(page: Page, cv, catastrophe: CatastropheData, path: Path) -> None:
    click(page.get_by_role("tab", name="Catastrophes"))
    options = cv.catastrophe_tab.catastrophe_dropdown.options
    choose_option(page, "Catastrophe", _option(options, catastrophe.catastrophe_id))
    click(page.get_by_role("button", name="Replay catastrophe"))
    replay = wait_until(
        lambda: _replay_of(cv, CatastropheScene, "catastrophe_id", catastrophe.catastrophe_id),
        what=f"the replay of catastrophe {catastrophe.catastrophe_id}",
    )
    frame = earliest_check(catastrophe).frame
    _go_to(page, cv, frame)
    _look_from_approach(cv, replay, catastrophe, frame)
    page.locator(".js-plotly-plot").last.scroll_into_view_if_needed()
    _settle(page, 2.5)
    page.screenshot(path=str(path))


def make_screenshots(out_dir: Path, data_dir: Path) -> list[Path]:
    """Write ``labeling.png``, ``interception.png`` and ``catastrophe.png`` of the demo in ``data_dir`` to
    ``out_dir`` (running the demo first where it has not finished); returns their paths."""
    started = time.monotonic()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / name for name in ("labeling.png", "interception.png", "catastrophe.png")]
    _say(started, f"the demo in {data_dir}: running what it has not finished (its MBHI run takes minutes)")
    demo = finished_demo(data_dir)
    demo.database.dispose()
    run, seed = demo.run, demo.seed
    with tempfile.TemporaryDirectory() as tmp:
        database = _copy_database(demo, Path(tmp))
        source = ReviewSource(database)
        interception = pick_interception(source, run.id, run.env_id)
        catastrophe = pick_catastrophe(source, run.id, run.env_id)
        _say(started, f"run {run.id} ({run.algo}, {run.status}): interception {interception.interception_id}, "
             f"catastrophe {catastrophe.catastrophe_id} ({catastrophe.cause}); opening the view")
        view = start_view(database, 0, demo.data_dir)
        try:
            with sync_playwright() as p:
                browser = launch_chromium(p)
                page = browser.new_context(viewport=VIEWPORT).new_page()
                page.set_default_timeout(PLAYWRIGHT_TIMEOUT_MS)
                open_view(page, view.port)
                cv = sign_in(page, view, seed.overseer_token, seed.overseer)
                _shoot_labelling(page, cv, seed, run.env_id, paths[0])
                _say(started, str(paths[0]))
                _shoot_interception(page, cv, seed, run.id, interception, paths[1])
                _say(started, str(paths[1]))
                _shoot_catastrophe(page, cv, catastrophe, paths[2])
                _say(started, str(paths[2]))
                browser.close()
        finally:
            view.stop()
            database.dispose()
    return paths


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/img"), help="folder for the PNG files")
    parser.add_argument(
        "--data-dir", type=Path, default=None,
        help="the demo's data folder: reused where its MBHI run has finished, else the demo runs there "
        "(default: a temporary folder)",
    )
    args = parser.parse_args()
    if args.data_dir is None:
        with tempfile.TemporaryDirectory() as tmp:
            paths = make_screenshots(args.out, Path(tmp))
    else:
        paths = make_screenshots(args.out, args.data_dir)
    for path in paths:
        print(path)


if __name__ == "__main__":
    main()
