#!/usr/bin/env python3
"""Peak RSS of `mrta serve` while it builds one session of ROBOTS robots and TASKS tasks
spread over an uploaded SIDE x SIDE open map (docs/BENCHMARKS.md, "Memory").

    benches/memory.py TASKS [ROBOTS] [SIDE] [-- extra serve flags]

Needs target/release/mrta (cargo build --release). Prints the reply, the base RSS (after the
upload) and the peak while the request ran, in MiB."""
import json, random, subprocess, sys, threading, time, urllib.request

args = sys.argv[1:]
extra = args[args.index("--") + 1:] if "--" in args else []
args = args[:args.index("--")] if "--" in args else args
tasks = int(args[0]); robots = int(args[1]) if len(args) > 1 else 1; side = int(args[2]) if len(args) > 2 else 1024
srv = subprocess.Popen(["target/release/mrta", "serve", "--http", "127.0.0.1:18183", "--grpc", "127.0.0.1:15153",
                        "--store", "memory", "--maps-dir", "maps", "--models-dir", "models"] + extra,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

def rss():
    for line in open(f"/proc/{srv.pid}/status"):
        if line.startswith("VmRSS"):
            return int(line.split()[1]) / 1024

def post(path, body, ctype="application/json"):
    r = urllib.request.Request("http://127.0.0.1:18183" + path, data=body.encode(), headers={"Content-Type": ctype})
    try:
        with urllib.request.urlopen(r, timeout=300) as f:
            return f.status, f.read()[:160]
    except urllib.error.HTTPError as e:
        return e.code, e.read()[:300]

try:
    for _ in range(200):
        try:
            urllib.request.urlopen("http://127.0.0.1:18183/readyz"); break
        except Exception:
            time.sleep(0.1)
    grid = "type octile\nheight %d\nwidth %d\nmap\n" % (side, side) + ("." * side + "\n") * side
    print("upload", post("/v1/maps?id=open", grid, "text/plain")[0])
    random.seed(1)
    cell = lambda: [random.randrange(side), random.randrange(side)]
    body = {"map_id": "open", "connectivity": 4, "speed": 1.0, "payload_types": 1, "policy": "edf",
            "robots": [{"id": f"r{i}", "cell": cell(), "capacity": [1.0]} for i in range(robots)],
            "tasks": [{"id": f"t{i}", "cell": cell(), "workload": 1.0, "payload": 0, "deadline": 1e6} for i in range(tasks)]}
    base = rss(); peak = [base]; done = [False]
    def watch():
        while not done[0]:
            peak[0] = max(peak[0], rss()); time.sleep(0.05)
    threading.Thread(target=watch, daemon=True).start()
    started = time.time()
    status, reply = post("/v1/sessions", json.dumps(body))
    took = time.time() - started
    time.sleep(1); done[0] = True
    print(f"status {status} in {took:.1f} s: {reply[:120]!r}")
    print(f"base {base:.0f} MiB, peak {peak[0]:.0f} MiB (+{peak[0] - base:.0f}), after {rss():.0f} MiB")
finally:
    srv.terminate()
