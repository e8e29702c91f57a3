#!/usr/bin/env python3
"""The cost of a session forecast (docs/BENCHMARKS.md, issue 19): a session per (size, policy) on a
running `mrta serve` at http://127.0.0.1:18282 (memory store), then 8 rounds of an event and two
GET .../forecast (a rollout, then the forecast kept for that state), and 20 GET of the session
itself, timed from the client. Usage: benches/forecast.py (after cargo build --release)."""
import json, subprocess, sys, time, urllib.request, statistics, os, tempfile
base = "http://127.0.0.1:18282"
def call(method, path, body=None):
    req = urllib.request.Request(base + path, method=method, data=None if body is None else json.dumps(body).encode(),
                                 headers={"content-type": "application/json"})
    with urllib.request.urlopen(req) as r:
        return json.loads(r.read() or b"null")
out = {}
for robots, tasks in [(7, 100), (35, 500)]:
    d = tempfile.mkdtemp()
    subprocess.run(["./target/release/mrta", "scenario", "gen", "--preset", "basic", "--map", "maps/maze-100-c10.map",
                    "--robots", str(robots), "--tasks", str(tasks), "--count", "1", "--seed", "7", "--out", d], check=True, capture_output=True)
    body = json.load(open(f"{d}/instance-0000.json")); body.pop("map"); body["map_id"] = "maze-100-c10"
    for policy in ["edf", "e2an-basic"]:
        body["policy"] = policy
        sid = call("POST", "/v1/sessions", body)["id"]
        # each round: an event (a new task) makes the state new, then two forecasts of it,
        # the first a rollout, the second the kept one
        rollout, kept = [], []
        for k in range(8):
            if k:
                call("POST", f"/v1/sessions/{sid}/events", {"type": "task_added", "time": 0.5 * k,
                     "task": {"id": f"extra-{k}", "cell": [1, 1], "workload": 5.0, "payload": 0, "deadline": 900.0}})
            for out in (rollout, kept):
                t = time.perf_counter(); f = call("GET", f"/v1/sessions/{sid}/forecast"); out.append((time.perf_counter() - t) * 1e3)
        ms = rollout[1:]
        view = []
        for _ in range(20):
            t = time.perf_counter(); call("GET", f"/v1/sessions/{sid}"); view.append((time.perf_counter() - t) * 1e3)
        print(f"{robots}/{tasks} {policy}: forecast p50 {statistics.median(ms):.2f} ms max {max(ms):.2f} ms ({len(f['tasks'])} tasks forecast); "
              f"kept (same state) p50 {statistics.median(kept):.2f} ms; GET session p50 {statistics.median(view):.2f} ms", flush=True)
