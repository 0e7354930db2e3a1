"""Throwaway: CPU of the two routes' service work (no HTTP), main thread vs worker threads."""
import sys, os, time, tempfile, threading, concurrent.futures
sys.path.insert(0, os.getcwd())
from fastapi.security import HTTPAuthorizationCredentials
from pydantic import TypeAdapter
from benchmarks.server import seed_project, overseer_tokens
from server.db import Database
from server.auth import authorise
from server.services import queue, labels
from server.schemas import QueueItem, LabelOut

qj = TypeAdapter(list[QueueItem]).dump_json
lj = TypeAdapter(list[LabelOut]).dump_json

def pair(db, pid, token):
    cred = HTTPAuthorizationCredentials(scheme="Bearer", credentials=token)
    with db.session() as s:
        u = authorise(s, cred, "overseer"); items = queue.next_items(s, u, pid, 10, 300.0)
    body = qj(items)
    with db.session() as s:
        u = authorise(s, cred, "overseer"); out = labels.put_labels(s, u, [(i.transition.id, False) for i in items])
    lj(out)

def run(db, pid, token, n):
    t = time.thread_time()
    for _ in range(n): pair(db, pid, token)
    return time.thread_time() - t

def main():
    tmp = tempfile.mkdtemp()
    db = Database(f"sqlite:///{tmp}/b.db"); db.upgrade()
    pid = seed_project(db, 40, 300)
    toks = overseer_tokens(db, [f"o{i}" for i in range(8)], "overseer")
    run(db, pid, toks[0], 20)
    for rep in range(2):
        n = 100
        print("main thread  ms/pair", round(1000 * run(db, pid, toks[0], n) / n, 2))
        with concurrent.futures.ThreadPoolExecutor(1) as ex:
            print("one worker   ms/pair", round(1000 * ex.submit(run, db, pid, toks[1], n).result() / n, 2))
        with concurrent.futures.ThreadPoolExecutor(8) as ex:
            w0 = time.perf_counter(); c0 = time.process_time()
            fs = [ex.submit(run, db, pid, toks[i], n // 4) for i in range(8)]
            tot = sum(f.result() for f in fs)
            print("8 workers    ms/pair", round(1000 * tot / (2 * n), 2), "process", round(1000*(time.process_time()-c0)/(2*n), 2))

if __name__ == "__main__": main()
