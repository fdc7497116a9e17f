"""`Policy` on its own: loading (bfloat16 parameters, norm stats from the checkpoint's assets, clear errors),
micro-batches equal single requests, noise is a pure function of the seed."""

from __future__ import annotations

import pathlib
import shutil

import numpy as np
import pytest

from priorvla_jax.data.errors import NormStatsError
from priorvla_jax.models import tree_paths
from priorvla_jax.serving.cli import micro_batch_sizes, parse_args
from priorvla_jax.serving.policy import Policy
from priorvla_jax.serving.requests import RequestError, noise_for_seed, parse_noise_seed


def test_parameters_load_in_bfloat16(reference_policy):
    dtypes = {str(v.dtype) for v in tree_paths.flatten(reference_policy.params).values()}
    assert dtypes == {"bfloat16"}
    assert reference_policy.action_horizon == 10 and reference_policy.action_dim == 14


def test_missing_norm_stats_is_a_clear_error(serving_checkpoint, tmp_path):
    shutil.copytree(serving_checkpoint / "params", tmp_path / "params")
    with pytest.raises(NormStatsError, match="assets/trossen/norm_stats.json"):
        Policy.from_checkpoint("priorvla_tiny", tmp_path, warmup=False)


def test_micro_batch_equals_single_requests(reference_policy, aloha_request):
    batched = Policy(reference_policy.train_config, reference_policy.params, reference_policy.norm_stats,
                     batch_sizes=(1, 4), warmup=False)
    requests = [
        {**aloha_request, "state": (aloha_request["state"] + 0.1 * i).astype(np.float32), "noise_seed": 50 + i}
        for i in range(3)  # padded to the compiled batch of 4
    ]
    outs = batched.infer_batch(requests)
    assert [o["policy_timing"]["batch_size"] for o in outs] == [3, 3, 3]
    for req, out in zip(requests, outs):
        np.testing.assert_allclose(out["actions"], reference_policy.infer(req)["actions"], atol=1e-5, rtol=0)


def test_noise_is_a_function_of_the_seed():
    np.testing.assert_array_equal(noise_for_seed(3, 10, 32), noise_for_seed(3, 10, 32))
    assert not np.array_equal(noise_for_seed(3, 10, 32), noise_for_seed(4, 10, 32))
    assert parse_noise_seed(np.uint64(2**64 - 1)) == 2**64 - 1
    assert parse_noise_seed(np.array(5)) == 5
    for bad in (-1, 2**64, 1.0, True, "1", None):
        with pytest.raises(RequestError):
            parse_noise_seed(bad)


def test_cli_defaults_are_safe():
    args = parse_args(["--config", "priorvla_tiny", "--checkpoint", "x"])
    assert args.host == "127.0.0.1" and args.port == 8000 and args.api_key is None
    assert args.max_message_mb == 32 and args.param_dtype is None and not args.debug  # None: the checkpoint's
    assert micro_batch_sizes(1) == (1,) and micro_batch_sizes(4) == (1, 2, 4) and micro_batch_sizes(6) == (1, 2, 4, 6)
    assert parse_args(["--config", "c", "--checkpoint", "x", "--debug", "--param-dtype", "float32"]).debug
    with pytest.raises(SystemExit):  # the config and the checkpoint are required
        parse_args(["--config", "priorvla_tiny"])


def test_the_served_dtype_defaults_to_the_checkpoints_own(tmp_path):
    """Without --param-dtype a checkpoint is served in the dtype it was trained in: its made.json's model dtype
    (a shipped base, a training step folder), else its config's (pi0.5's paper configs: bfloat16)."""
    import json

    from priorvla_jax.serving.cli import served_dtype

    shipped = pathlib.Path(__file__).parents[2] / "pretrained" / "pi05_mw_base"
    assert served_dtype("pi05_mw_base", str(shipped)) == "float32"  # the shipped base's made.json
    assert served_dtype("priorvla_mw", str(tmp_path)) == "float32"  # no made.json: the tiny config's float32
    assert served_dtype("priorvla_libero_spatial", str(tmp_path)) == "bfloat16"  # the paper config's
    (tmp_path / "made.json").write_text(json.dumps({"model": {"dtype": "bfloat16"}}))
    assert served_dtype("priorvla_mw", str(tmp_path)) == "bfloat16"
