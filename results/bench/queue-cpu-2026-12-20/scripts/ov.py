import threading, time, httpx, os, resource
def lat2(url, project_id, tokens, rounds, warmup=1):
    q, l = [], []
    lock = threading.Lock()
    def overseer(token):
        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=60) as client:
            for r in range(warmup + rounds):
                s = time.perf_counter()
                resp = client.post(f"/api/projects/{project_id}/queue", params={"n": 10}); resp.raise_for_status()
                e = time.perf_counter() - s
                body = {"labels": [{"transition_id": i["transition"]["id"], "catastrophe": False} for i in resp.json()]}
                s2 = time.perf_counter()
                client.post("/api/labels", json=body).raise_for_status()
                e2 = time.perf_counter() - s2
                if r >= warmup:
                    with lock: q.append(e); l.append(e2)
    c0 = time.process_time(); w0 = time.perf_counter()
    ts = [threading.Thread(target=overseer, args=(t,)) for t in tokens]
    [t.start() for t in ts]; [t.join() for t in ts]
    return q, l, time.process_time() - c0, time.perf_counter() - w0
