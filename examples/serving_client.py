"""Example robot-side client: connects to `serve_policy.py` exactly as openpi's example programs do.

    # robot / simulator side (needs only openpi-client: pip install openpi-client)
    python examples/serving_client.py --port 8000 --policy aloha --steps 30 [--api-key KEY]

It uses openpi-client's `WebsocketClientPolicy` and `ActionChunkBroker` unchanged when openpi-client is
installed, and otherwise this project's equivalent client (`priorvla_jax.serving.client`). Observations are
random, in the format openpi's ALOHA / LIBERO / DROID clients send.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def example_observation(policy: str, *, seed: int = 0, prompt: str | None = None) -> dict:
    """A random observation in the format openpi's example clients send for `policy`."""
    rng = np.random.default_rng(seed)

    def image(chw: bool):
        img = rng.integers(0, 256, (224, 224, 3), dtype=np.uint8)
        return np.ascontiguousarray(img.transpose(2, 0, 1)) if chw else img

    if policy == "aloha":
        obs = {
            "state": rng.uniform(-1, 1, 14).astype(np.float32),
            "images": {cam: image(True) for cam in ("cam_high", "cam_left_wrist", "cam_right_wrist")},
        }
    elif policy == "libero":
        obs = {
            "observation/image": image(False),
            "observation/wrist_image": image(False),
            "observation/state": rng.uniform(-1, 1, 8),
            "prompt": "put the bowl on the plate",
        }
    elif policy == "droid":
        obs = {
            "observation/exterior_image_1_left": image(False),
            "observation/wrist_image_left": image(False),
            "observation/joint_position": rng.uniform(-1, 1, 7),
            "observation/gripper_position": rng.uniform(0, 1, 1),
            "prompt": "put the marker in the cup",
        }
    else:
        raise KeyError(f"unknown policy {policy!r}; expected aloha, libero or droid")
    if prompt is not None:
        obs["prompt"] = prompt
    return obs


def _connect(host: str, port: int, api_key: str | None):
    try:
        from openpi_client import websocket_client_policy

        print("using openpi-client's WebsocketClientPolicy")
        return websocket_client_policy.WebsocketClientPolicy(host=host, port=port, api_key=api_key)
    except ImportError:
        from priorvla_jax.serving.client import WebsocketClient

        print("openpi-client not installed; using priorvla_jax.serving.client.WebsocketClient")
        return WebsocketClient(host, port, api_key=api_key)


def _broker(policy, horizon: int):
    """openpi's ActionChunkBroker: one server call per action chunk, one action per control step."""
    try:
        from openpi_client import action_chunk_broker

        return action_chunk_broker.ActionChunkBroker(policy, action_horizon=horizon)
    except ImportError:
        return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8000)
    parser.add_argument("--api-key", default=None)
    parser.add_argument("--policy", choices=("aloha", "libero", "droid"), default=None,
                        help="observation format (default: the server's metadata 'policy')")
    parser.add_argument("--steps", type=int, default=30, help="control steps to run")
    parser.add_argument("--prompt", default=None)
    args = parser.parse_args()

    policy = _connect(args.host, args.port, args.api_key)
    meta = policy.get_server_metadata()
    print("server metadata:", meta)
    kind = args.policy or meta.get("policy", "aloha")
    horizon = int(meta["action_horizon"])
    broker = _broker(policy, horizon)
    chunk, used = None, horizon
    start = time.perf_counter()
    for step in range(args.steps):
        obs = example_observation(kind, seed=step, prompt=args.prompt)
        if broker is not None:
            action = broker.infer(obs)["actions"]  # [action_dim]: one step of the current chunk
        else:
            if used >= horizon:
                chunk, used = policy.infer(obs)["actions"], 0
            action, used = chunk[used], used + 1
        if step == 0:
            print(f"action shape {np.shape(action)}, first action {np.round(action, 3)}")
    elapsed = time.perf_counter() - start
    print(f"{args.steps} control steps in {elapsed:.2f} s")


if __name__ == "__main__":
    main()
