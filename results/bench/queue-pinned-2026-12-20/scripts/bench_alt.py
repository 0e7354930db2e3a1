"""benchmarks.server.figures() with the API pinned (as landed) or not (argv[1] == 'nopin'): alternated A/B runs."""
import json, sys
import server.api_cpu as api_cpu
import benchmarks.server as bench

if __name__ == "__main__":
    if sys.argv[1] == "nopin":
        api_cpu.pin_serving_thread = lambda: None
        start = bench.start_cli_server
        bench.start_cli_server = lambda *a: start(*a, "--no-pin-api")
    out = bench.figures()
    print(json.dumps({k: v for k, v in out.items() if k.startswith("queue")}))
