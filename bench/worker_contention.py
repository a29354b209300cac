"""How a real `pdimpact serve` keeps its speed beside other work: the time of a tiny job (POST to
succeeded, seen by the client) with the machine as it is and with two CPU-bound processes beside
the service, and the p99 of GET /jobs/{id} while a standard job runs, for each worker configuration.

Configurations: `default` (the service's defaults: one worker per core, one thread each, nice 0)
and `niced` (what the service did before: one worker with every core's thread at nice 10). They
alternate in pairs, so both sides of a ratio are measured in the same minutes. Prints one JSON
object; the load average before each phase is in it. Usage:

    .venv/bin/python bench/worker_contention.py [--pairs 2] [--jobs 3] [--requests 300]
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
from service_latency import ROOT, free_port, sample, stats, wait

CONFIGS = {"default": {}, "niced": {"PDIMPACT_WORKERS": "1", "PDIMPACT_THREADS": "2", "PDIMPACT_WORKER_NICE": "10"}}
JOB_TIMEOUT_S = 400.0


def hogs(n: int) -> list:
    """n CPU-bound processes at normal priority (stopped by the caller)."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def job_time(client: httpx.Client, body: dict) -> float:
    """Seconds from POST to succeeded, polled every 50 ms; JOB_TIMEOUT_S when it did not finish."""
    t0 = time.perf_counter()
    jid = client.post("/jobs", json=body).json()["id"]
    while time.perf_counter() - t0 < JOB_TIMEOUT_S:
        status = client.get(f"/jobs/{jid}").json()["status"]
        if status in ("succeeded", "failed", "cancelled"):
            assert status == "succeeded", status
            return time.perf_counter() - t0
        time.sleep(0.05)
    client.post(f"/jobs/{jid}/cancel")
    return JOB_TIMEOUT_S


def measure(name: str, env: dict, args, speed: list) -> dict:
    port = free_port()
    data = Path(tempfile.mkdtemp(prefix="pdimpact-contention-"))
    proc = subprocess.Popen([sys.executable, "-m", "pdimpact.cli", "serve", "--port", str(port), "--data", str(data)],
                            cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT), **env},
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    client = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60)
    out: dict = {"config": name}
    try:
        wait(lambda: client.get("/health").json()["workers"]["state"] == "running", 600, "the workers")
        w = client.get("/health").json()["workers"]
        out["workers"], out["threads_per_worker"] = len(w.get("processes") or []), w.get("threads_per_worker")
        tiny = lambda: {"nose": "conical", "impact_velocity": speed.pop(), "preset": "tiny"}  # noqa: E731
        job_time(client, tiny())  # first job of a worker: kernels loaded, not timed
        for phase, n_hogs in (("as_is", 0), ("two_hogs", 2)):
            started = hogs(n_hogs)
            try:
                time.sleep(1.0 if n_hogs else 0.0)
                load = os.getloadavg()[0]
                times = [job_time(client, tiny()) for _ in range(args.jobs)]
                jid = client.post("/jobs", json={"nose": "hemispherical", "impact_velocity": speed.pop(),
                                                 "preset": "standard"}).json()["id"]
                wait(lambda j=jid: client.get(f"/jobs/{j}").json()["simulated_time"] > 0, 300, "the standard job")
                polls = stats(sample(client, f"/jobs/{jid}", args.requests))
                running = client.get(f"/jobs/{jid}").json()["status"] == "running"
                client.post(f"/jobs/{jid}/cancel")
            finally:
                for h in started:
                    h.kill()
                    h.wait()
            out[phase] = {"load_1min": round(load, 2), "tiny_job_s": [round(t, 2) for t in times],
                          "tiny_job_median_s": round(statistics.median(times), 2),
                          "status_get_while_standard_runs": polls, "standard_still_running": running}
        out["loaded_over_as_is"] = round(out["two_hogs"]["tiny_job_median_s"] / out["as_is"]["tiny_job_median_s"], 2)
    finally:
        client.close()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=3, help="tiny jobs per phase")
    ap.add_argument("--requests", type=int, default=300, help="status GETs while the standard job runs")
    ap.add_argument("--configs", default="niced,default")
    args = ap.parse_args()
    speed = [150.0 + 0.01 * k for k in range(1000)]  # every job its own scene: no cache hits
    runs = [measure(name, CONFIGS[name], args, speed)
            for _ in range(args.pairs) for name in args.configs.split(",")]
    print(json.dumps({"cores": os.cpu_count(), "runs": runs}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
