"""labeling_ui/playback.py: the per-client playback state machine, without a browser."""

import pytest

from labeling_ui.playback import SPEEDS, Playback


def test_speeds_span_quarter_to_eight():
    assert SPEEDS[0] == 0.25 and SPEEDS[-1] == 8.0
    assert list(SPEEDS) == sorted(SPEEDS)


def test_paused_playback_does_not_move():
    pb = Playback(10, frames_per_second=10)
    assert pb.advance(5.0) == 0
    assert not pb.playing


@pytest.mark.parametrize("speed", SPEEDS)
def test_speed_scales_frames_per_second(speed):
    pb = Playback(1000, frames_per_second=10)
    pb.set_speed(speed)
    pb.play()
    frame = 0
    for _ in range(40):  # 4 s of wall time in 0.1 s ticks
        frame = pb.advance(0.1)
    assert frame == pytest.approx(10 * speed * 4, abs=1)


def test_fractional_frames_carry_over():
    pb = Playback(100, frames_per_second=10)
    pb.set_speed(0.25)
    pb.play()
    frames = [pb.advance(0.1) for _ in range(8)]  # 0.25 frames per tick
    assert frames == [0, 0, 0, 1, 1, 1, 1, 2]


def test_unknown_speed_is_refused():
    pb = Playback(10)
    with pytest.raises(ValueError, match="speed must be one of"):
        pb.set_speed(3.0)
    assert pb.speed == 1.0


def test_end_stops_without_loop():
    pb = Playback(5, frames_per_second=10)
    pb.play()
    assert pb.advance(10.0) == 4
    assert not pb.playing
    pb.play()  # playing a finished episode starts it over
    assert pb.frame == 0 and pb.playing


def test_loop_wraps_around():
    pb = Playback(5, frames_per_second=10)
    pb.set_loop(True)
    pb.play()
    assert pb.advance(0.3) == 3
    assert pb.advance(0.3) == 1  # 3 + 3 = 6 -> 6 mod 5
    assert pb.playing


def test_scrub_is_clamped_to_the_episode():
    pb = Playback(7)
    assert pb.seek(3) == 3
    assert pb.seek(-4) == 0
    assert pb.seek(99) == 6
    assert pb.frame == 6


def test_step_pauses_and_stays_in_bounds():
    pb = Playback(4, frames_per_second=10)
    pb.play()
    assert pb.step(1) == 1 and not pb.playing
    assert pb.step(5) == 3
    assert pb.step(-1) == 2
    assert pb.step(-10) == 0


def test_toggle():
    pb = Playback(4)
    assert pb.toggle() is True
    assert pb.toggle() is False


def test_load_resets_frame_but_keeps_speed_and_loop():
    pb = Playback(10)
    pb.set_speed(4.0)
    pb.set_loop(True)
    pb.seek(8)
    pb.play()
    pb.load(3)
    assert (pb.frame, pb.playing, pb.n_frames, pb.speed, pb.loop) == (0, False, 3, 4.0, True)


def test_bad_inputs_name_the_problem():
    with pytest.raises(ValueError, match="at least one frame"):
        Playback(0)
    with pytest.raises(ValueError, match="frames_per_second"):
        Playback(3, frames_per_second=0)
    with pytest.raises(ValueError, match="dt"):
        Playback(3).advance(-1.0)
