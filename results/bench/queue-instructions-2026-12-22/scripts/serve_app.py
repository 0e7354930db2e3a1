"""The service on DATABASE_URL served by uvicorn in this process's main thread on PORT (no view, no job
runner): the process ``ir_pairs.py`` runs under callgrind. Ends on SIGTERM (uvicorn's graceful exit)."""
import sys
import tempfile

import uvicorn

from server.app import create_app
from server.db import Database

url, port = sys.argv[1], int(sys.argv[2])
app = create_app(Database(url), tempfile.mkdtemp(), upgrade=False)
uvicorn.run(app, host="127.0.0.1", port=port, log_level="warning", access_log=False)
