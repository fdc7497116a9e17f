"""Serving speed: round-trip latency (p50, p99) and requests/s through a real `serve_policy.py`
process with 1 and 4 concurrent clients, against the bare in-process `Policy.infer` time.

    python scripts/perf/serving.py [--config priorvla_tiny] [--checkpoint DIR] [--requests 200]

Without --checkpoint, a random checkpoint of the config is written to a temporary folder. Each client
sends the golden openpi ALOHA-real request (4 cameras at 224x224, ~600 KB) if the shared folder is there,
else a random observation of the same shape. Prints a markdown table (docs/serving.md records one).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import re
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO_ROOT / "src"))


def _request(policy_name: str) -> dict:
    from priorvla_jax.serving import msgpack_numpy

    shared = pathlib.Path(os.environ.get("PRIORVLA_SHARED_DIR", REPO_ROOT.parent / "shared"))
    golden = {"aloha": "request_aloha_real", "libero": "request_libero", "droid": "request_droid"}[policy_name]
    path = shared / "fixtures" / "openpi_wire" / f"{golden}.msgpack"
    if path.is_file():
        return msgpack_numpy.unpackb(path.read_bytes())
    sys.path.insert(0, str(REPO_ROOT / "examples"))
    from serving_client import example_observation

    return example_observation(policy_name)


def _stats(latencies_s: list[float], wall_s: float) -> dict:
    ms = np.asarray(latencies_s) * 1e3
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)), "rps": len(ms) / wall_s}


def bench_bare(policy, request: dict, n: int) -> dict:
    for _ in range(5):
        policy.infer(request)
    lat, model = [], []
    start = time.perf_counter()
    for i in range(n):
        t = time.perf_counter()
        out = policy.infer({**request, "noise_seed": i})
        lat.append(time.perf_counter() - t)
        model.append(out["policy_timing"]["infer_ms"])
    res = _stats(lat, time.perf_counter() - start)
    res["model_p50"] = float(np.percentile(model, 50))
    return res


def bench_server(port: int, request: dict, clients: int, n_per_client: int) -> dict:
    from priorvla_jax.serving.client import WebsocketClient

    conns = [WebsocketClient("127.0.0.1", port) for _ in range(clients)]
    for c in conns:
        for _ in range(3):
            c.infer(request)
    lat: list[float] = []
    lock = threading.Lock()
    batch_sizes: list[int] = []

    def run(c, k):
        mine, sizes = [], []
        for i in range(n_per_client):
            t = time.perf_counter()
            out = c.infer({**request, "noise_seed": k * 100_000 + i})
            mine.append(time.perf_counter() - t)
            sizes.append(out["policy_timing"]["batch_size"])
        with lock:
            lat.extend(mine)
            batch_sizes.extend(sizes)

    threads = [threading.Thread(target=run, args=(c, k)) for k, c in enumerate(conns)]
    start = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    res = _stats(lat, time.perf_counter() - start)
    res["mean_batch"] = float(np.mean(batch_sizes))
    for c in conns:
        c.close()
    return res


def start_server(config: str, checkpoint: pathlib.Path, max_batch: int, log: pathlib.Path) -> tuple[subprocess.Popen, int]:
    out = open(log, "wb")
    proc = subprocess.Popen(
        [sys.executable, str(REPO_ROOT / "serve_policy.py"), "--config", config, "--checkpoint", str(checkpoint),
         "--port", "0", "--max-batch", str(max_batch)],
        stdout=out, stderr=subprocess.STDOUT,
    )
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        m = re.search(r"on ws://127\.0\.0\.1:(\d+) ", log.read_text(errors="replace"))
        if m:
            return proc, int(m.group(1))
        if proc.poll() is not None:
            raise RuntimeError(f"server exited:\n{log.read_text()}")
        time.sleep(0.2)
    proc.kill()
    raise RuntimeError("server did not start")


def main() -> None:
    parser = argparse.ArgumentParser(prog="perf/serving.py", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="priorvla_tiny")
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--requests", type=int, default=200, help="requests per client")
    parser.add_argument("--max-batch", type=int, nargs="*", default=[1, 4], help="server settings to compare")
    args = parser.parse_args()

    import jax

    from priorvla_jax.serving import msgpack_numpy
    from priorvla_jax.serving.policy import Policy
    from priorvla_jax.training.config import get_config

    tmp = pathlib.Path(tempfile.mkdtemp(prefix="bench_serving_"))
    if args.checkpoint is None:
        from priorvla_jax.tiny_checkpoint import write_random_checkpoint

        checkpoint = write_random_checkpoint(args.config, tmp / "ckpt")
    else:
        checkpoint = pathlib.Path(args.checkpoint)
    request = _request(get_config(args.config).data.policy)

    rows = []
    policy = Policy.from_checkpoint(args.config, checkpoint)
    bare = bench_bare(policy, request, args.requests)
    del policy
    rows.append(("`Policy.infer` (in process)", "-", 1, bare))
    for max_batch in args.max_batch:
        proc, port = start_server(args.config, checkpoint, max_batch, tmp / f"server_{max_batch}.log")
        try:
            for clients in (1, 4):
                rows.append(("server round trip", max_batch, clients, bench_server(port, request, clients, args.requests)))
        finally:
            proc.terminate()
            proc.wait(30)

    size_kb = len(msgpack_numpy.packb(request)) / 1e3
    print(f"\nconfig {args.config}, {args.requests} requests per client, device {jax.devices()[0].device_kind}, "
          f"{os.cpu_count()} CPU cores; request {size_kb:.0f} kB\n")
    print("| path | --max-batch | clients | p50 ms | p99 ms | requests/s | mean batch |")
    print("|---|---|---|---|---|---|---|")
    for name, mb, clients, r in rows:
        batch = f"{r['mean_batch']:.2f}" if "mean_batch" in r else "-"
        print(f"| {name} | {mb} | {clients} | {r['p50']:.1f} | {r['p99']:.1f} | {r['rps']:.0f} | {batch} |")
    print(f"\nmodel call alone (policy_timing.infer_ms, p50): {bare['model_p50']:.1f} ms")


if __name__ == "__main__":
    main()
