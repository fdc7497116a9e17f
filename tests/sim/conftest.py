"""Shared sim fixtures: small images and few seeds keep the suite fast on 2 CPU cores."""

# isort: off
import asyncio
import threading

import pytest

import priorvla_jax.sim  # noqa: F401  (sets MUJOCO_GL=egl before anything imports mujoco)

import gym_aloha  # noqa: E402,F401  (project dependencies: a missing one fails loudly, never skips)
import mujoco  # noqa: E402,F401
# isort: on

from priorvla_jax.serving import msgpack_numpy  # noqa: E402

SIZE = 64


class StubServer:
    """asyncio websockets server on 127.0.0.1 (port 0) in a background thread: the metadata frame first,
    then per request {"actions": [horizon, 14], "policy_timing", "server_timing"}. `reply(i, request)` makes the
    actions of the i-th request (global count); returning a str sends a text (error) frame."""

    def __init__(self, reply, horizon: int = 10):
        self.reply, self.horizon = reply, horizon
        self.requests: list[dict] = []
        self.connections = 0
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        assert self._ready.wait(10), "stub server did not start"

    def _run(self):
        asyncio.set_event_loop(self._loop)
        self._loop.run_until_complete(self._start())
        self._ready.set()
        self._loop.run_forever()

    async def _start(self):
        from websockets.asyncio.server import serve

        self._server = await serve(self._handle, "127.0.0.1", 0, compression=None, max_size=None)
        self.port = self._server.sockets[0].getsockname()[1]

    async def _handle(self, ws):
        self.connections += 1
        await ws.send(msgpack_numpy.packb({"stub": True, "action_horizon": self.horizon}))
        async for frame in ws:
            request = msgpack_numpy.unpackb(frame)
            self.requests.append(request)
            actions = self.reply(len(self.requests) - 1, request)
            if isinstance(actions, str):
                await ws.send(actions)
                continue
            await ws.send(msgpack_numpy.packb({"actions": actions, "policy_timing": {"infer_ms": 0.1},
                                               "server_timing": {"infer_ms": 0.2}}))

    def close(self):
        async def stop():
            self._server.close()
            await self._server.wait_closed()

        asyncio.run_coroutine_threadsafe(stop(), self._loop).result(10)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(10)


@pytest.fixture
def stub():
    servers = []

    def make(reply, horizon: int = 10):
        servers.append(StubServer(reply, horizon))
        return servers[-1]

    yield make
    for s in servers:
        s.close()


@pytest.fixture(scope="session")
def make_env():
    from priorvla_jax.sim import env as env_lib
    from priorvla_jax.sim import scenes

    envs = []

    def make(task="transfer_cube", mode="easy", pool="train", cameras=tuple(env_lib.CAMERAS), size=SIZE):
        e = env_lib.AlohaSimEnv(env_lib.SimConfig(task=task, cameras=cameras, height=size, width=size,
                                                  scene=scenes.SceneConfig(mode=mode, pool=pool)))
        envs.append(e)
        return e

    yield make
    for e in envs:
        e.close()
