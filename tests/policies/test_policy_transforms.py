"""Each policy's input/output transforms on openpi's golden requests, plus full-pipeline round trips."""

import dataclasses

import numpy as np
import pytest

import policies
from priorvla_jax.data import transforms as T
from priorvla_jax.data.errors import DataDtypeError, DataKeyError, DataShapeError, NormStatsError
from priorvla_jax.data.normalize import NormStats, load_norm_stats, save_norm_stats
from priorvla_jax.data.tokenizer import TINY_TOKENIZER_PATH, PromptTokenizer
from priorvla_jax.serving import msgpack_numpy

CAMS = ("base_0_rgb", "left_wrist_0_rgb", "right_wrist_0_rgb")


def _request(wire_dir, name):
    return msgpack_numpy.unpackb((wire_dir / f"request_{name}.msgpack").read_bytes())


def _stats(dim, seed):
    rng = np.random.default_rng(seed)
    q01 = rng.uniform(-2, -0.5, dim)
    q99 = q01 + rng.uniform(0.5, 3, dim)
    return NormStats(mean=(q01 + q99) / 2, std=rng.uniform(0.2, 2, dim), q01=q01, q99=q99)


def _pipeline(policy, mode="quantile", default_prompt=None):
    stats = {"state": _stats(policy.state_dim, 1), "actions": _stats(policy.action_dim, 2)}
    cfg = T.PipelineConfig(
        policy=policy, norm_stats=stats, tokenizer=PromptTokenizer(str(TINY_TOKENIZER_PATH)),
        norm_mode=mode, default_prompt=default_prompt,
    )
    return cfg, T.compose(T.input_transforms(cfg, repack=None)), T.compose(T.output_transforms(cfg))


# ------------------------------------------------------------------------------------------- libero


def test_libero_inputs_on_golden_request(wire_dir, decoded):
    out = policies.get_policy("libero").inputs(_request(wire_dir, "libero"))
    np.testing.assert_array_equal(out["images"]["base_0_rgb"], decoded["request_libero/observation/image"])
    np.testing.assert_array_equal(out["images"]["left_wrist_0_rgb"], decoded["request_libero/observation/wrist_image"])
    assert out["images"]["right_wrist_0_rgb"].shape == (224, 224, 3) and not out["images"]["right_wrist_0_rgb"].any()
    assert out["image_masks"] == {"base_0_rgb": True, "left_wrist_0_rgb": True, "right_wrist_0_rgb": False}
    assert out["state"].dtype == np.float32
    np.testing.assert_allclose(out["state"], decoded["request_libero/observation/state"], rtol=1e-7)
    assert out["prompt"] == str(decoded["request_libero/prompt"])
    assert "actions" not in out


def test_libero_outputs_cut_to_seven():
    model_actions = np.random.default_rng(0).normal(size=(10, 32)).astype(np.float32)
    out = policies.get_policy("libero").outputs({"actions": model_actions})
    np.testing.assert_array_equal(out["actions"], model_actions[:, :7])


def test_libero_accepts_chw_float_images_and_bytes_prompt(wire_dir, decoded):
    req = _request(wire_dir, "libero")
    hwc = decoded["request_libero/observation/image"]
    req["observation/image"] = np.transpose(hwc, (2, 0, 1)).astype(np.float32) / 255.0
    req["prompt"] = b"pick up the bowl"
    out = policies.get_policy("libero").inputs(req)
    np.testing.assert_array_equal(out["images"]["base_0_rgb"], hwc)  # float k/255 rounds back to k
    assert out["prompt"] == "pick up the bowl"


# ------------------------------------------------------------------------------------------- aloha


def _pi_state_reference(state):
    """Independent re-derivation of openpi's adapt_to_pi state conversion."""
    s = np.asarray(state, np.float64) * np.array([1, -1, -1, 1, 1, 1, 1] * 2)
    for i in (6, 13):
        lin = s[i] * (0.05800 - 0.01844) + 0.01844
        ang = np.arcsin(np.clip((0.022**2 + lin**2 - 0.036**2) / (2 * 0.022 * lin), -1, 1))
        s[i] = (ang - 0.5476) / (1.6296 - 0.5476)
    return s


def test_aloha_real_request_maps_cameras_and_ignores_cam_low(wire_dir, decoded):
    out = policies.get_policy("aloha", adapt_to_pi=True).inputs(_request(wire_dir, "aloha_real"))
    chw = lambda k: np.transpose(decoded[f"request_aloha_real/images/{k}"], (1, 2, 0))  # noqa: E731
    np.testing.assert_array_equal(out["images"]["base_0_rgb"], chw("cam_high"))
    np.testing.assert_array_equal(out["images"]["left_wrist_0_rgb"], chw("cam_left_wrist"))
    np.testing.assert_array_equal(out["images"]["right_wrist_0_rgb"], chw("cam_right_wrist"))
    assert all(out["image_masks"][c] for c in CAMS)
    for img in out["images"].values():  # cam_low must not leak into any model camera
        assert not np.array_equal(img, chw("cam_low"))
    np.testing.assert_allclose(out["state"], _pi_state_reference(decoded["request_aloha_real/state"]), atol=1e-6)
    assert out["prompt"] == "fold the towel"


def test_aloha_without_adapt_keeps_state(wire_dir, decoded):
    out = policies.get_policy("aloha", adapt_to_pi=False).inputs(_request(wire_dir, "aloha_real"))
    np.testing.assert_array_equal(out["state"], decoded["request_aloha_real/state"])


def test_aloha_sim_request_missing_wrists_and_prompt(wire_dir, decoded):
    req = _request(wire_dir, "aloha_sim")
    policy = policies.get_policy("aloha", adapt_to_pi=False, default_prompt="transfer the cube")
    out = policy.inputs(req)
    assert out["image_masks"] == {"base_0_rgb": True, "left_wrist_0_rgb": False, "right_wrist_0_rgb": False}
    assert not out["images"]["left_wrist_0_rgb"].any() and not out["images"]["right_wrist_0_rgb"].any()
    assert "prompt" not in out
    assert out["state"].dtype == np.float32  # float64 on the wire
    np.testing.assert_allclose(out["state"], decoded["request_aloha_sim/state"], rtol=1e-6)
    # The pipeline fills the config's default prompt.
    _, inputs, _ = _pipeline(policy)
    sample = inputs(req)
    assert sample["prompt"] == "transfer the cube"
    assert sample["state"].shape == (32,) and sample["tokenized_prompt"].shape == (200,)
    assert sample["images"]["base_0_rgb"].shape == (224, 224, 3)


def test_aloha_outputs_invert_action_conversion():
    policy = policies.get_policy("aloha", adapt_to_pi=True)
    robot = np.random.default_rng(3).uniform(0.1, 0.9, size=(50, 14)).astype(np.float32)
    model_space = policy.inputs({"state": np.zeros(14), "images": {"cam_high": np.zeros((3, 8, 8), np.uint8)},
                                 "actions": robot})["actions"]
    # Independent check of the gripper action conversion: (a + 0.6213) * ... formula of openpi.
    want_grip = robot[:, 6] * (1.4910 + 0.6213) - 0.6213 - 0.5476
    np.testing.assert_allclose(model_space[:, 6], want_grip, atol=1e-6)
    np.testing.assert_allclose(model_space[:, 1], -robot[:, 1], atol=0)
    padded = np.concatenate([model_space, np.zeros((50, 18), np.float32)], axis=1)
    np.testing.assert_allclose(policy.outputs({"actions": padded})["actions"], robot, atol=1e-6)


def test_aloha_unknown_camera_is_an_error(wire_dir):
    req = _request(wire_dir, "aloha_sim")
    req["images"]["cam_top"] = req["images"]["cam_high"]
    with pytest.raises(DataKeyError, match="cam_top"):
        policies.get_policy("aloha").inputs(req)


# ------------------------------------------------------------------------------------------- droid


def test_droid_inputs_on_golden_request(wire_dir, decoded):
    out = policies.get_policy("droid").inputs(_request(wire_dir, "droid"))
    np.testing.assert_array_equal(out["images"]["base_0_rgb"], decoded["request_droid/observation/exterior_image_1_left"])
    np.testing.assert_array_equal(out["images"]["left_wrist_0_rgb"], decoded["request_droid/observation/wrist_image_left"])
    assert out["image_masks"]["right_wrist_0_rgb"] is False
    want = np.concatenate([decoded["request_droid/observation/joint_position"], decoded["request_droid/observation/gripper_position"]])
    np.testing.assert_allclose(out["state"], want, rtol=1e-7)
    assert out["prompt"] == "put the marker in the cup"


def test_droid_scalar_gripper_and_output_dims(wire_dir):
    req = _request(wire_dir, "droid")
    req["observation/gripper_position"] = np.float64(0.25)
    policy = policies.get_policy("droid")
    assert policy.inputs(req)["state"][7] == np.float32(0.25)
    assert policy.outputs({"actions": np.ones((15, 32), np.float32)})["actions"].shape == (15, 8)
    assert policies.get_policy("droid", joint_position_actions=True).delta_mask == (True,) * 7 + (False,)


# ------------------------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("mode", ["quantile", "zscore"])
@pytest.mark.parametrize("name,options,dim", [("aloha", {"adapt_to_pi": True}, 14), ("aloha", {"adapt_to_pi": False}, 14),
                                              ("libero", {}, 7), ("droid", {"joint_position_actions": True}, 8)])
def test_pipeline_round_trip_returns_actions(wire_dir, name, options, dim, mode):
    request = _request(wire_dir, {"aloha": "aloha_real"}.get(name, name))
    policy = policies.get_policy(name, **options)
    actions = np.random.default_rng(5).uniform(0.05, 0.95, size=(10, dim)).astype(np.float32)
    _, inputs, outputs = _pipeline(policy, mode)
    sample = inputs({**request, "actions": actions})
    assert sample["actions"].shape == (10, 32) and not sample["actions"][:, dim:].any()
    if policy.delta_mask is not None:  # delta really applied: some normalised dims differ from the no-delta path
        cfg = _pipeline(policy, mode)[0]
        no_delta_cfg = dataclasses.replace(cfg, policy=dataclasses.replace(policy, delta_mask=None))
        no_delta = T.compose(T.input_transforms(no_delta_cfg, repack=None))
        assert not np.allclose(no_delta({**request, "actions": actions})["actions"], sample["actions"])
    back = outputs({"actions": sample["actions"], "state": sample["state"]})["actions"]
    assert back.shape == (10, dim)
    np.testing.assert_allclose(back, actions, atol=1e-5)


def test_normalize_formula_against_numpy():
    cfg, _, _ = _pipeline(policies.get_policy("libero"))
    s = cfg.norm_stats["state"]
    x = np.random.default_rng(0).normal(size=(4, 8))
    got = T.Normalize(cfg.norm_stats, "quantile")({"state": x})["state"]
    np.testing.assert_allclose(got, (x - s.q01) / (s.q99 - s.q01 + 1e-6) * 2 - 1, rtol=1e-6)
    got = T.Normalize(cfg.norm_stats, "zscore")({"state": x})["state"]
    np.testing.assert_allclose(got, (x - s.mean) / (s.std + 1e-6), rtol=1e-6)


# ------------------------------------------------------------------------------------------- bad input


def test_missing_key_names_it(wire_dir):
    req = _request(wire_dir, "libero")
    del req["observation/state"]
    with pytest.raises(DataKeyError, match="observation/state"):
        policies.get_policy("libero").inputs(req)
    req = _request(wire_dir, "droid")
    del req["observation/wrist_image_left"]
    with pytest.raises(DataKeyError, match="observation/wrist_image_left"):
        policies.get_policy("droid").inputs(req)


def test_wrong_shape_and_dtype_name_key_and_expectation(wire_dir):
    req = _request(wire_dir, "libero")
    req["observation/state"] = np.zeros(7)
    with pytest.raises(DataShapeError, match=r"'observation/state' must have shape \[\.\.\., 8\], got \(7,\)"):
        policies.get_policy("libero").inputs(req)
    req = _request(wire_dir, "aloha_real")
    req["state"] = np.zeros(14, dtype=np.int64)
    with pytest.raises(DataDtypeError, match="'state' must be float32 or float64, got dtype int64"):
        policies.get_policy("aloha").inputs(req)
    req = _request(wire_dir, "aloha_real")
    req["images"]["cam_high"] = np.zeros((224, 224), np.uint8)
    with pytest.raises(DataShapeError, match="images/cam_high"):
        policies.get_policy("aloha").inputs(req)
    req = _request(wire_dir, "libero")
    req["observation/image"] = np.zeros((224, 224, 3), np.int32)
    with pytest.raises(DataDtypeError, match="observation/image.*int32"):
        policies.get_policy("libero").inputs(req)


def test_stats_file_shorter_than_data_names_file(tmp_path, wire_dir):
    path = save_norm_stats(tmp_path / "libero" / "norm_stats.json", {"state": _stats(6, 0), "actions": _stats(7, 1)})
    stats = load_norm_stats(path)
    policy = policies.get_policy("libero")
    cfg = T.PipelineConfig(policy=policy, norm_stats=stats, tokenizer=PromptTokenizer(str(TINY_TOKENIZER_PATH)))
    with pytest.raises(NormStatsError, match=rf"{path}.*dimension 6.*data has dimension 8"):
        T.compose(T.input_transforms(cfg, repack=None))(_request(wire_dir, "libero"))


def test_no_prompt_and_no_default_is_an_error(wire_dir):
    _, inputs, _ = _pipeline(policies.get_policy("aloha"))
    with pytest.raises(DataKeyError, match="no 'prompt'.*default_prompt"):
        inputs(_request(wire_dir, "aloha_sim"))


def test_the_first_lookup_registers_the_shipped_policies_in_a_fresh_interpreter():
    # No caller imports `policies` first (compute_norm_stats did not, and found none): the registry imports
    # it at its first lookup, and importing the data layer or the configs alone does not import it.
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import priorvla_jax.data.data_config, priorvla_jax.data.loader, priorvla_jax.data.compute_norm_stats\n"
        "import priorvla_jax.training.config\n"
        "assert 'policies' not in sys.modules, sorted(m for m in sys.modules if m.startswith('policies'))\n"
        "from priorvla_jax.data import policy_base\n"
        "assert policy_base.make_policy('aloha', adapt_to_pi=False).name == 'aloha'\n"
        "import policies\n"
        "assert set(policies.POLICY_NAMES) <= set(policy_base.registered_policies()), policies.POLICY_NAMES\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr


def test_policy_registry_names_what_is_registered():
    from priorvla_jax.data import policy_base

    assert set(policies.POLICY_NAMES) <= set(policy_base.registered_policies())
    assert policy_base.make_policy("aloha", adapt_to_pi=False).name == "aloha"
    with pytest.raises(DataKeyError, match=r"unknown policy 'franka'.*registered policies: \['libero', 'aloha', 'droid'"):
        policy_base.make_policy("franka")
    with pytest.raises(ValueError, match="'aloha' is already registered"):
        policy_base.register_policy("aloha", lambda **_: None)
