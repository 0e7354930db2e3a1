"""benchmarks.server.figures() with the landed pinning, and (argv[1] == 'noping') PostgreSQL's pool_pre_ping off in the in-process server."""
import json, sys
import sqlalchemy
import server.db as db
import benchmarks.server as bench

if __name__ == "__main__":
    if sys.argv[1] == "noping":
        db.create_engine = lambda url, **kw: sqlalchemy.create_engine(url, **{k: v for k, v in kw.items() if k != "pool_pre_ping"})
    out = bench.figures()
    print(json.dumps({k: v for k, v in out.items() if k.startswith("queue") and "postgresql" in k and "workers" not in k}))
