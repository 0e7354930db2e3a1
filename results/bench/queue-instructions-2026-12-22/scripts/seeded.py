"""What ir_pairs.py and workers2_p95.py share: the bench's project (``benchmarks.server.seed_project``: 40
episodes of 300 steps) and eight overseers in a fresh database, a SQLite file or one on
$MBHI_TEST_POSTGRES_URL's server (else a throwaway one: ``benchmarks.server.postgres_database``)."""
import contextlib
import tempfile
from collections.abc import Iterator
from pathlib import Path

import benchmarks.server as bench
from server.db import Database


@contextlib.contextmanager
def seeded_database(backend: str) -> Iterator[tuple[str, int, list[str]]]:
    """``(url, project_id, tokens)`` on ``backend`` ("pg" or "sqlite"); the database is gone afterwards."""
    with contextlib.ExitStack() as stack:
        url = (stack.enter_context(bench.postgres_database()) if backend == "pg"
               else f"sqlite:///{Path(stack.enter_context(tempfile.TemporaryDirectory())) / 'bench.db'}")
        database = Database(url)
        database.upgrade()
        project_id = bench.seed_project(database, 40, 300)
        tokens = bench.overseer_tokens(database, [f"o{i}" for i in range(8)], "overseer")
        database.dispose()
        yield url, project_id, tokens
