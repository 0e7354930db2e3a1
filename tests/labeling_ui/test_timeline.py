"""labeling_ui/timeline.py: the HTML timeline strip (viser has no timeline widget)."""

import pytest

from labeling_ui import timeline


def test_one_cell_per_transition_when_short():
    labels = [None, False, True, None]
    cells = timeline.cells(labels, current=2, highlights=[3])
    assert [c.label for c in cells] == labels
    assert [c.current for c in cells] == [False, False, True, False]
    assert [c.highlighted for c in cells] == [False, False, False, True]


def test_long_episodes_are_binned_and_a_catastrophe_wins_its_bin():
    labels = [False] * 1000
    labels[517] = True
    cells = timeline.cells(labels, current=0, max_cells=100)
    assert len(cells) == 100
    assert sum(c.stop - c.start for c in cells) == 1000
    flagged = [c for c in cells if c.label is True]
    assert len(flagged) == 1 and flagged[0].start <= 517 < flagged[0].stop
    assert all(c.label is False for c in cells if c is not flagged[0])


def test_blocker_p_is_the_bins_maximum():
    cells = timeline.cells([None] * 4, 0, blocker_p=[0.1, 0.9, None, 0.3], max_cells=2)
    assert [c.blocker_p for c in cells] == [0.9, 0.3]


def test_render_marks_labels_and_counts():
    html = timeline.render([True, False, None], 1, highlights=[0], highlight_name="interception")
    assert html.count('data-label="True"') == 1
    assert html.count('data-label="False"') == 1
    assert "catastrophe 1" in html and "safe 1" in html and "open 1" in html
    assert "interception" in html
    assert "t = 1 / 2" in html


def test_mismatched_blocker_p_is_refused():
    with pytest.raises(ValueError, match="blocker_p has 2 entries for 3"):
        timeline.cells([None] * 3, 0, blocker_p=[0.1, 0.2])


def test_empty_episode():
    assert "No episode" in timeline.render([], 0)
