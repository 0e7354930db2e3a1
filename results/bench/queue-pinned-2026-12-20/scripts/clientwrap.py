import time
from benchmarks.overseers import queue_latencies

def timed(*args):
    import os
    if os.environ.get('PIN', ',').split(',')[1]:
        os.sched_setaffinity(0, {int(os.environ['PIN'].split(',')[1])})
    c0, t0 = time.process_time(), time.perf_counter()
    lat = queue_latencies(*args)
    return lat, time.process_time() - c0, time.perf_counter() - t0
