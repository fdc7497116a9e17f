"""Shared sim fixtures: small images and few seeds keep the suite fast on 2 CPU cores."""

# isort: off
import asyncio
import threading

import numpy as np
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

    def __init__(self, reply, horizon: int = 10, metadata: dict | None = None):
        self.reply, self.horizon = reply, horizon
        self.metadata = {"stub": True, "action_horizon": horizon, **(metadata or {})}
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
        await ws.send(msgpack_numpy.packb(self.metadata))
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

    def make(reply, horizon: int = 10, metadata: dict | None = None):
        servers.append(StubServer(reply, horizon, metadata))
        return servers[-1]

    yield make
    for s in servers:
        s.close()


@pytest.fixture(scope="session")
def make_env():
    from priorvla_jax.sim.aloha import env as env_lib
    from priorvla_jax.sim.aloha import scenes

    envs = []

    def make(task="transfer_cube", mode="easy", pool="train", cameras=tuple(env_lib.CAMERAS), size=SIZE):
        e = env_lib.AlohaSimEnv(env_lib.SimConfig(task=task, cameras=cameras, height=size, width=size,
                                                  scene=scenes.SceneConfig(mode=mode, pool=pool)))
        envs.append(e)
        return e

    yield make
    for e in envs:
        e.close()


def _assert_dataset_holds(root, staged, cameras, repo_id="priorvla/aloha_sim"):
    """Every frame LeRobot reads back from root equals the staged episodes' frames, in order: images (as
    LeRobot returns them, float [3, H, W] in [0, 1]), state, action, task, episode and frame index."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(repo_id, root=root)
    i = 0
    for episode, path in enumerate(staged):
        with np.load(path) as z:
            want = {k: z[k] for k in z.files}
        assert len(want["states"]) == len(want["actions"]) > 0
        for t in range(len(want["states"])):
            frame = ds[i]
            where = f"{path.name} frame {t} (dataset index {i})"
            assert (int(frame["episode_index"]), int(frame["frame_index"])) == (episode, t), where
            assert frame["task"] == str(want["prompt"]), where
            np.testing.assert_array_equal(frame["observation.state"].numpy(), want["states"][t], err_msg=where)
            np.testing.assert_array_equal(frame["action"].numpy(), want["actions"][t], err_msg=where)
            for c in cameras:
                image = frame[f"observation.images.{c}"].numpy()
                assert image.shape == want[f"image_{c}"][t].shape, where
                np.testing.assert_array_equal(np.round(image * 255).astype(np.uint8), want[f"image_{c}"][t],
                                              err_msg=f"{where}, {c}")
            i += 1
    assert len(ds) == i


@pytest.fixture
def assert_dataset_holds():
    """assert_dataset_holds(root, staged, cameras, repo_id): the dataset written from the staged episodes
    (sim/demo_writer.py's npz files) holds exactly their frames, in order, as LeRobot reads them back."""
    return _assert_dataset_holds
