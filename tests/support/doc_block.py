"""A table that a docs test makes from records, between ``<!-- NAME -->`` and ``<!-- end NAME -->`` in a
doc: the test compares the doc's block with what the records make, and the test run as a module
(``python -m tests.test_docs_...``) writes it anew."""

from __future__ import annotations

import re
from pathlib import Path


class DocBlock:
    """The blocks named ``name`` in ``doc``."""

    def __init__(self, doc: Path, name: str) -> None:
        self.doc = doc
        self.name = name
        self._pattern = re.compile(rf"<!-- {re.escape(name)} -->\n(.*?)\n?<!-- end {re.escape(name)} -->", re.S)

    def blocks(self) -> list[str]:
        """The text of each block, in the doc's order."""
        return self._pattern.findall(self.doc.read_text())

    def single(self) -> str:
        """The doc's one block of this name, stripped; fails naming the doc when it holds none or several."""
        blocks = self.blocks()
        assert len(blocks) == 1, f"{self.doc.name} holds one {self.name} block, not {len(blocks)}"
        return blocks[0].strip()

    def rewrite(self, rendered: str) -> None:
        """Put ``rendered`` in every block of the doc (the file is left alone when nothing changes)."""
        text = self.doc.read_text()
        updated = self._pattern.sub(lambda _: f"<!-- {self.name} -->\n{rendered}\n<!-- end {self.name} -->", text)
        if updated != text:
            self.doc.write_text(updated)
            print(f"rewrote the {self.name} block of {self.doc}")
