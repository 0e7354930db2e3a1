import json, tempfile
from pathlib import Path
from server.db import Database
from benchmarks.server import measure, postgres_database

if __name__ == "__main__":
    with postgres_database() as url:
        db = Database(url)
        out = measure(db, Path(tempfile.mkdtemp()) / "d", False)
        db.dispose()
    print(json.dumps({k: v for k, v in out.items() if k.startswith("queue")}))
