"""Per-client playback of one episode: a small state machine with no viser in it.

A frame is a transition: frame ``i`` shows where transition ``i`` of the episode led (its ``s_next``), so
"the current transition" that an overseer flags is always the frame on screen, with no off-by-one.
The clock is advanced by whoever owns the playback (the view's ticker thread) with the wall time that
passed; at 1x an episode plays at ``frames_per_second`` transitions a second.
"""

from __future__ import annotations

import threading

SPEEDS: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
"""The playback speeds the overseer can pick, slowest first."""


class Playback:
    """Play, pause, step, scrub, speed and loop over ``n_frames`` frames.

    Thread-safe: GUI callbacks (viser's thread pool) and the ticker thread share one instance.

    Args:
        n_frames: number of frames (transitions) of the episode, at least 1.
        frames_per_second: frames shown per second of wall time at speed 1x.
    """

    def __init__(self, n_frames: int, frames_per_second: float = 20.0) -> None:
        if frames_per_second <= 0:
            raise ValueError(f"frames_per_second must be positive, got {frames_per_second}")
        self.frames_per_second = float(frames_per_second)
        self._lock = threading.Lock()
        self.speed = 1.0
        self.loop = False
        self.load(n_frames)

    def load(self, n_frames: int) -> None:
        """Start over on a new episode of ``n_frames`` frames, paused at frame 0 (speed and loop stay)."""
        if n_frames < 1:
            raise ValueError(f"an episode to play needs at least one frame, got n_frames={n_frames}")
        with self._lock:
            self.n_frames = int(n_frames)
            self.frame = 0
            self.playing = False
            self._clock = 0.0  # fractional frames accumulated since the last whole frame

    @property
    def last_frame(self) -> int:
        """Index of the final frame."""
        return self.n_frames - 1

    def play(self) -> None:
        """Start playing; from the end of a finished episode, start again at frame 0."""
        with self._lock:
            if self.frame == self.last_frame and not self.loop:
                self.frame = 0
            self.playing = True
            self._clock = 0.0

    def pause(self) -> None:
        """Stop the clock where it is."""
        with self._lock:
            self.playing = False
            self._clock = 0.0

    def toggle(self) -> bool:
        """Play if paused, pause if playing; returns whether it now plays."""
        if self.playing:
            self.pause()
        else:
            self.play()
        return self.playing

    def seek(self, frame: int) -> int:
        """Scrub to ``frame``, clamped to ``[0, last_frame]``; returns the frame now shown."""
        with self._lock:
            self.frame = min(max(int(frame), 0), self.last_frame)
            self._clock = 0.0
            return self.frame

    def step(self, delta: int = 1) -> int:
        """Pause and move ``delta`` frames (negative steps back), clamped to the episode."""
        self.pause()
        return self.seek(self.frame + delta)

    def set_speed(self, speed: float) -> None:
        """Pick one of :data:`SPEEDS`."""
        if speed not in SPEEDS:
            raise ValueError(f"speed must be one of {SPEEDS}, got {speed}")
        with self._lock:
            self.speed = float(speed)

    def set_loop(self, loop: bool) -> None:
        """Loop back to frame 0 at the end (instead of stopping there)."""
        with self._lock:
            self.loop = bool(loop)

    def advance(self, dt: float) -> int:
        """Let ``dt`` seconds of wall time pass; returns the frame now shown.

        While playing, ``dt * frames_per_second * speed`` frames go by (fractions carry over to the next
        call). At the end the playback wraps to frame 0 when looping, otherwise stops on the last frame.
        """
        if dt < 0:
            raise ValueError(f"dt must be >= 0, got {dt}")
        with self._lock:
            if not self.playing:
                return self.frame
            self._clock += dt * self.frames_per_second * self.speed
            whole = int(self._clock)
            self._clock -= whole
            target = self.frame + whole
            if target > self.last_frame:
                if self.loop:
                    target %= self.n_frames
                else:
                    target = self.last_frame
                    self.playing = False
                    self._clock = 0.0
            self.frame = target
            return self.frame
