"""What a dropdown that lists stored rows has chosen: the id behind its value."""

from __future__ import annotations


def chosen_id(dropdown, ids: list[int]) -> int | None:
    """The id of ``dropdown``'s chosen option, whose options name ``ids`` in the same order; None when
    nothing is listed or the value is none of its options."""
    options = list(dropdown.options)
    if not ids or dropdown.value not in options:
        return None
    return ids[options.index(dropdown.value)]
