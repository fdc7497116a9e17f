"""openpi's wire protocol against real server processes: golden request frames in, openpi-readable replies
out; the server's reply packer reproduces openpi's bytes; the metadata frame decodes."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from priorvla_jax.serving import msgpack_numpy
from priorvla_jax.serving.server import pack_reply

EXPECTED_ACTION_DIM = {"aloha": 14, "libero": 7, "droid": 8}
HORIZON = 10  # the tiny configs' action horizon
GOLDEN_NAME_TO_POLICY = {
    "request_aloha_sim": "aloha", "request_aloha_real": "aloha", "request_libero": "libero", "request_droid": "droid",
}


@pytest.mark.parametrize("name", ["request_aloha_sim", "request_aloha_real", "request_libero", "request_droid"])
def test_golden_request_bytes_get_actions(golden, server_for, name):
    server = server_for(name)
    with server.connect() as client:
        reply = client.send_raw(golden[name])
    assert isinstance(reply, bytes), f"server answered with an error frame: {reply}"
    # What openpi-client reads: a map whose arrays carry bin keys.
    plain = msgpack.unpackb(reply, raw=False)
    assert list(plain) == ["actions", "policy_timing", "server_timing"]
    assert set(plain["actions"]) == {b"__ndarray__", b"data", b"dtype", b"shape"}
    out = msgpack_numpy.unpackb(reply)
    actions = out["actions"]
    assert actions.dtype == np.float32
    assert actions.shape == (client.metadata["action_horizon"], client.metadata["action_dim"])
    assert actions.shape == (HORIZON, EXPECTED_ACTION_DIM[GOLDEN_NAME_TO_POLICY[name]])
    assert np.all(np.isfinite(actions))
    assert out["policy_timing"]["infer_ms"] > 0
    assert out["server_timing"]["infer_ms"] >= out["policy_timing"]["infer_ms"]



def test_server_packer_reproduces_golden_reply(golden, decoded_golden):
    d = decoded_golden
    packer = msgpack_numpy.Packer()
    args = (
        d["reply_actions/actions"],
        {"infer_ms": float(d["reply_actions/policy_timing/infer_ms"])},
        {
            "infer_ms": float(d["reply_actions/server_timing/infer_ms"]),
            "prev_total_ms": float(d["reply_actions/server_timing/prev_total_ms"]),
        },
    )
    # Twice through the same (reused, per-connection) packer: no state leaks between messages.
    assert pack_reply(packer, *args) == golden["reply_actions"]
    assert pack_reply(packer, *args) == golden["reply_actions"]


def test_metadata_frames_decode(golden, aloha_server, libero_server, droid_server):
    theirs = msgpack_numpy.unpackb(golden["metadata"])
    assert set(theirs) == {"reset_pose", "action_horizon", "action_dim"}
    for server, policy, config in (
        (aloha_server, "aloha", "priorvla_tiny"),
        (libero_server, "libero", "priorvla_tiny_libero"),
        (droid_server, "droid", "priorvla_tiny_droid"),
    ):
        with server.connect() as client:
            meta = msgpack_numpy.unpackb(client.metadata_frame)
            assert meta == msgpack.unpackb(client.metadata_frame, raw=False)  # plain msgpack, nothing numpy
        assert meta["config_name"] == config
        assert meta["policy"] == policy
        assert meta["action_horizon"] == HORIZON
        assert meta["action_dim"] == EXPECTED_ACTION_DIM[policy]
        if policy == "aloha":
            # The same items as openpi's real-ALOHA metadata frame.
            assert set(theirs) <= set(meta)
            np.testing.assert_allclose(meta["reset_pose"], theirs["reset_pose"])
        else:
            assert "reset_pose" not in meta


def test_request_without_prompt_uses_default_prompt(golden, aloha_server, reference_policy):
    request = msgpack_numpy.unpackb(golden["request_aloha_sim"])
    assert "prompt" not in request  # openpi's ALOHA-sim client sends none
    assert reference_policy.default_prompt == "transfer the cube"
    with aloha_server.connect() as client:
        assert client.metadata["default_prompt"] == "transfer the cube"
        served = client.infer({**request, "noise_seed": 11})["actions"]
        other = client.infer({**request, "prompt": "fold the towel", "noise_seed": 11})["actions"]
    explicit = reference_policy.infer({**request, "prompt": "transfer the cube", "noise_seed": 11})["actions"]
    np.testing.assert_allclose(served, explicit, atol=1e-5)
    assert np.max(np.abs(other - served)) > 1e-4, "the prompt does not change the actions: test is vacuous"


def test_noise_seed_reproduces_and_server_generator_varies(aloha_request, aloha_server, reference_policy):
    with aloha_server.connect() as client:
        a = client.infer({**aloha_request, "noise_seed": 123})["actions"]
        b = client.infer({**aloha_request, "noise_seed": 123})["actions"]
        c = client.infer(aloha_request)["actions"]  # noise from the server's seeded generator
        d = client.infer(aloha_request)["actions"]
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(a, reference_policy.infer({**aloha_request, "noise_seed": 123})["actions"], atol=1e-5)
    assert np.max(np.abs(c - d)) > 1e-4
    assert np.max(np.abs(a - c)) > 1e-4
