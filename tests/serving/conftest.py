"""Serving test set-up: one random tiny checkpoint, one real `serve_policy.py` process per config (started
together, once per session, always terminated), a reference `Policy` in the test process, and a small
client speaking openpi's protocol the way `openpi-client`'s `WebsocketClientPolicy` does.

Servers (all on 127.0.0.1, port chosen by the OS):
  aloha  (priorvla_tiny):        --api-key, --max-batch 4 --batch-timeout-ms 2 (micro-batching on),
                                 --max-message-mb 2
  libero (priorvla_tiny_libero): defaults, no API key
  droid  (priorvla_tiny_droid):  --num-steps 8000: a deliberately slow inference (> 1 s) for the
                                 responsiveness test
The finaliser of each server checks that it is still alive and healthy after the whole suite, then stops
it with SIGTERM (droid: SIGINT) and checks that it exits cleanly with status 0.
"""

from __future__ import annotations

import os
import pathlib
import re
import signal
import subprocess
import sys
import threading
import time
import urllib.request

import pytest

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
API_KEY = "test-key-7f3a9c"
MAX_MESSAGE_MB = 2
SLOW_NUM_STEPS = 8000
CKPT_SEED = 1
_READY = re.compile(r"on ws://127\.0\.0\.1:(\d+) ")

SERVER_SPECS = {
    "aloha": dict(
        config="priorvla_tiny",
        # bfloat16, as the reference policy (Policy.from_checkpoint's default); the tiny config's own is float32.
        args=["--api-key", API_KEY, "--max-batch", "4", "--batch-timeout-ms", "2", "--max-message-mb", str(MAX_MESSAGE_MB),
              "--param-dtype", "bfloat16"],
        stop=signal.SIGTERM,
    ),
    "libero": dict(config="priorvla_tiny_libero", args=[], stop=signal.SIGTERM),
    "droid": dict(config="priorvla_tiny_droid", args=["--num-steps", str(SLOW_NUM_STEPS)], stop=signal.SIGINT),
}
GOLDEN_TO_SERVER = {
    "request_aloha_sim": "aloha",
    "request_aloha_real": "aloha",
    "request_libero": "libero",
    "request_droid": "droid",
}


class ServerProcess:
    """A `serve_policy.py` subprocess; its log goes to a file (shown when something fails). It runs in `cwd`
    (a relative checkpoint path is relative to it)."""

    def __init__(self, name: str, config: str, checkpoint: pathlib.Path, args: list[str], log_dir: pathlib.Path,
                 stop_signal: int, api_key: str | None = None, cwd: pathlib.Path = REPO_ROOT):
        self.name, self.config, self.api_key, self.stop_signal, self.cwd = name, config, api_key, stop_signal, cwd
        self.log_path = log_dir / f"server_{name}.log"
        self.cmd = [sys.executable, str(REPO_ROOT / "serve_policy.py"), "--config", config, "--checkpoint",
                    str(checkpoint), "--host", "127.0.0.1", "--port", "0", *args]
        self.proc: subprocess.Popen | None = None
        self.port: int | None = None
        self._log = None
        self.launcher: threading.Thread | None = None  # set when the start is deferred
        self._signalled = False

    def start(self, env: dict[str, str]) -> None:
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(
            self.cmd, stdout=self._log, stderr=subprocess.STDOUT, cwd=self.cwd, env=env
        )

    def _poll_port(self) -> int | None:
        match = _READY.search(self.log())
        return int(match.group(1)) if match else None

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except FileNotFoundError:  # e.g. a concurrent pytest run rotated the base temp directory away
            return f"<log {self.log_path} is gone>"

    def wait_ready(self, timeout: float = 240.0) -> ServerProcess:
        deadline = time.monotonic() + timeout
        if self.launcher is not None:
            self.launcher.join(timeout)
        if self.proc is None:
            pytest.fail(f"server {self.name} was never started (the server it waits for failed):\n{self.log_path}")
        while self.port is None:
            self.port = self._poll_port()
            if self.port is not None:
                break
            if self.proc.poll() is not None:
                pytest.fail(f"server {self.name} exited with {self.proc.returncode} before serving:\n{self.log()}")
            if time.monotonic() > deadline:
                pytest.fail(f"server {self.name} not ready after {timeout} s:\n{self.log()}")
            time.sleep(0.1)
        return self

    @property
    def uri(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    def healthz(self, timeout: float = 5.0) -> tuple[int, str]:
        with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/healthz", timeout=timeout) as resp:
            return resp.status, resp.read().decode()

    def connect(self, api_key: str | None = "default", **kwargs) -> Client:
        return Client(self.uri, self.api_key if api_key == "default" else api_key, **kwargs)

    def signal_stop(self) -> None:
        """Sends the stop signal once (a second one during the exit would kill the process)."""
        if self.launcher is not None:
            self.launcher.join(300)
        if self.proc is not None and self.proc.poll() is None and not self._signalled:
            self._signalled = True
            self.proc.send_signal(self.stop_signal)

    def stop(self) -> int | None:
        """Waits for the exit after `signal_stop` (kills it after 30 s)."""
        self.signal_stop()
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._log.close()
        return self.proc.returncode


class Client:
    """What openpi-client's WebsocketClientPolicy does, with the raw frames exposed for tests."""

    def __init__(self, uri: str, api_key: str | None, open_timeout: float = 30.0):
        import websockets.sync.client

        from priorvla_jax.serving import msgpack_numpy

        self._mp = msgpack_numpy
        headers = {"Authorization": f"Api-Key {api_key}"} if api_key else None
        # openpi's exact call; legacy=True is what websockets 17 does by default, minus its DeprecationWarning.
        self.ws = websockets.sync.client.connect(
            uri, compression=None, max_size=None, additional_headers=headers, open_timeout=open_timeout, legacy=True
        )
        self.metadata_frame = self.ws.recv(timeout=30)
        self.metadata = msgpack_numpy.unpackb(self.metadata_frame)

    def send_raw(self, frame: bytes | str, timeout: float = 60.0) -> bytes | str:
        self.ws.send(frame)
        return self.ws.recv(timeout=timeout)

    def infer(self, obs: dict, timeout: float = 60.0) -> dict:
        reply = self.send_raw(self._mp.packb(obs), timeout)
        if isinstance(reply, str):
            raise RuntimeError(f"Error in inference server:\n{reply}")
        return self._mp.unpackb(reply)

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@pytest.fixture(scope="session")
def golden(wire_dir) -> dict[str, bytes]:
    """{name: frame bytes} of every golden request, plus reply_actions and metadata."""
    names = sorted(p.stem for p in wire_dir.glob("request_*.msgpack"))
    assert set(names) == set(GOLDEN_TO_SERVER), f"golden requests changed: {names}"
    return {p.stem: p.read_bytes() for p in wire_dir.glob("*.msgpack")}


@pytest.fixture(scope="session")
def decoded_golden(decoded):
    return decoded


@pytest.fixture(scope="session")
def serving_checkpoint(tmp_path_factory) -> pathlib.Path:
    """One random checkpoint for the three tiny configs (same model): params + three assets folders."""
    from priorvla_jax.tiny_checkpoint import write_random_checkpoint, write_random_norm_stats

    out = tmp_path_factory.mktemp("serving_ckpt")
    write_random_checkpoint("priorvla_tiny", out, seed=CKPT_SEED)
    for name in ("priorvla_tiny_libero", "priorvla_tiny_droid"):
        write_random_norm_stats(name, out, seed=CKPT_SEED)
    return out


@pytest.fixture(scope="session")
def started_servers(serving_checkpoint, tmp_path_factory):
    """Starts the servers (they compile in parallel); finalisers stop them whatever happens.

    They share a JAX compilation cache: aloha starts once libero is serving, so its batch-1 program (the
    same as libero's) is a cache hit; it compiles only its micro-batch sizes 2 and 4.
    """
    log_dir = tmp_path_factory.mktemp("serving_logs")
    env = {
        **os.environ,
        "JAX_COMPILATION_CACHE_DIR": str(tmp_path_factory.mktemp("jax_cache")),
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
    }
    servers = {
        name: ServerProcess(
            name, spec["config"], serving_checkpoint, spec["args"], log_dir, spec["stop"],
            api_key=API_KEY if "--api-key" in spec["args"] else None,
        )
        for name, spec in SERVER_SPECS.items()
    }
    try:
        servers["libero"].start(env)
        servers["droid"].start(env)

        def start_aloha_after_libero():
            deadline = time.monotonic() + 240
            libero = servers["libero"]
            while libero._poll_port() is None and libero.proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.1)
            servers["aloha"].start(env)

        servers["aloha"].launcher = threading.Thread(target=start_aloha_after_libero, daemon=True)
        servers["aloha"].launcher.start()
        yield servers
    finally:
        problems = []
        status = {}
        for name, server in servers.items():
            alive = server.proc is not None and server.proc.poll() is None
            healthy = False
            for _ in range(3):  # a loaded CI machine may be slow to answer
                if not alive or server.port is None:
                    break
                try:
                    healthy = server.healthz(timeout=10)[0] == 200
                    break
                except OSError:
                    time.sleep(1)
            status[name] = (alive, healthy)
        for server in servers.values():
            server.signal_stop()  # all at once: each takes a few seconds to exit
        for name, server in servers.items():
            alive, healthy = status[name]
            code = server.stop()
            if server.port is None:
                continue  # never got ready: the tests that needed it already failed
            if not (alive and healthy):
                problems.append(f"server {name} was not alive and healthy at the end of the suite")
            if code != 0:  # 0 only through the clean shutdown path (connections closed, worker joined)
                problems.append(f"server {name} exited with {code} on {server.stop_signal!r}, expected 0")
        if problems:
            logs = "\n".join(f"--- {n} ---\n{s.log()[-3000:]}" for n, s in servers.items())
            pytest.fail("\n".join(problems) + "\n" + logs, pytrace=False)


def _ready(started_servers, name) -> ServerProcess:
    return started_servers[name].wait_ready()


@pytest.fixture(scope="session")
def aloha_server(started_servers) -> ServerProcess:
    return _ready(started_servers, "aloha")


@pytest.fixture(scope="session")
def libero_server(started_servers) -> ServerProcess:
    return _ready(started_servers, "libero")


@pytest.fixture(scope="session")
def droid_server(started_servers) -> ServerProcess:
    return _ready(started_servers, "droid")


@pytest.fixture(scope="session")
def server_for(started_servers):
    """name of a golden request -> its ready server."""
    return lambda request_name: _ready(started_servers, GOLDEN_TO_SERVER[request_name])


@pytest.fixture(scope="session")
def reference_policy(started_servers, serving_checkpoint):
    """The aloha server's policy, built in the test process (servers were started first, so they compile
    meanwhile)."""
    from priorvla_jax.serving.policy import Policy

    return Policy.from_checkpoint("priorvla_tiny", serving_checkpoint)


@pytest.fixture(scope="session")
def aloha_request(golden):
    from priorvla_jax.serving import msgpack_numpy

    return msgpack_numpy.unpackb(golden["request_aloha_real"])
