"""What fewer round trips could give on PostgreSQL, at most: the pool's pre-ping off and the label request's
check for unknown transitions skipped (a measurement, not a fix: an unknown id would then fail on the
foreign key), alternated with the landed code on one database: `python ab_lean.py pg ROUNDS REPS`.
Its upsert is the landed one's (``server.upsert_many`` since 6011e52; the figures in ab-runs.jsonl are
of code 5853a20, whose upsert was insertmanyvalues)."""
import json
import sys

import benchmarks.server as bench
from queue_setup import bench_app, timed_phase
from server.models import Label, utcnow
from server.schemas import LabelOut
from server.services import labels
from server.upsert_many import upsert_many


def lean_put_labels(session, user, items, source="human"):
    """``labels.put_labels`` without its statement that finds unknown transitions."""
    latest = {int(t): bool(c) for t, c in items}
    now = utcnow()
    stored = upsert_many(
        session.connection(), Label.__table__, labels._on_conflict_update,
        varying={"transition_id": list(latest), "catastrophe": list(latest.values())},
        shared={"user_id": user.id, "source": source, "created_at": now, "updated_at": now},
    )
    rows = {r.transition_id: r for r in stored}
    labels.release_locks(session, user, list(latest))
    return [LabelOut.model_validate(rows[t]) for t in latest]


def main():
    backend, rounds, reps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    landed_put_labels = labels.put_labels
    with bench_app(backend) as (app, project_id, tokens):
        engine = app.state.database.engine
        for rep in range(reps):
            for variant in ("landed", "lean"):
                lean = variant == "lean"
                engine.pool._pre_ping = not lean
                labels.put_labels = lean_put_labels if lean else landed_put_labels
                with bench.running_server(app) as url:
                    figures = timed_phase(url, project_id, tokens, rounds)
                print(json.dumps({"backend": backend, "rep": rep, "variant": variant, **figures}), flush=True)


if __name__ == "__main__":
    main()
