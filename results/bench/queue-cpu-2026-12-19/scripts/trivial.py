import sys, os, time, threading, tempfile
sys.path.insert(0, os.getcwd())
import httpx, uvicorn
from fastapi import FastAPI
from starlette.applications import Starlette
from starlette.responses import Response
from starlette.routing import Route
from benchmarks.server import running_server

def bare_fastapi():
    app = FastAPI()
    @app.get("/api/health")
    async def h(): return {"ok": True}
    return app
def bare_starlette():
    async def h(request): return Response(b'{"ok":true}', media_type="application/json")
    return Starlette(routes=[Route("/api/health", h)])
def mbhi():
    from server.app import create_app
    from server.db import Database
    tmp = tempfile.mkdtemp(); db = Database(f"sqlite:///{tmp}/x.db"); db.upgrade()
    app = create_app(db, tmp)
    @app.get("/api/zzz")
    async def z(): return {"ok": True}
    print("routes", len(app.routes))
    return app
PATH="/api/health"
for name, make in [("starlette", bare_starlette), ("fastapi", bare_fastapi), ("mbhi", mbhi)]:
    app = make()
    PATH = "/api/zzz" if name == "mbhi" else "/api/health"
    with running_server(app) as url:
        with httpx.Client(base_url=url) as c:
            for _ in range(50): c.get(PATH)
            # server runs in a thread of this process: measure its thread CPU via process_time minus client
            n = 1000
            t0 = time.process_time(); w0 = time.perf_counter()
            for _ in range(n): c.get(PATH).raise_for_status()
            print(name, "process cpu ms/request (client+server)", round(1000*(time.process_time()-t0)/n, 3), "wall", round(1000*(time.perf_counter()-w0)/n,3))
