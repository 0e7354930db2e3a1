"""What fewer round trips could give on PostgreSQL, at most: the pool's pre-ping off and the label request's
check for unknown transitions skipped (a measurement, not a fix: an unknown id would then fail on the
foreign key), alternated with the landed code on one database: `python ab_lean.py pg ROUNDS REPS`."""
import json
import sys

import server.bench as bench
from queue_setup import bench_app, timed_phase
from server.models import utcnow
from server.schemas import LabelOut
from server.services import labels


def lean_put_labels(session, user, items, source="human"):
    """``labels.put_labels`` without its statement that finds unknown transitions."""
    latest = {int(t): bool(c) for t, c in items}
    now = utcnow()
    params = [{"transition_id": t, "user_id": user.id, "catastrophe": c, "source": source, "created_at": now, "updated_at": now}
              for t, c in latest.items()]
    rows = {r.transition_id: r for r in session.connection().execute(labels._upsert(session.get_bind().dialect.name), params)}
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
