"""The metaworld policy on a real env request: cameras, state, prompt, 4-D actions through the pipeline."""

from __future__ import annotations

import numpy as np
import pytest

import policies
from priorvla_jax.data import transforms as T
from priorvla_jax.data.errors import DataKeyError, DataShapeError
from priorvla_jax.data.normalize import NormStats
from priorvla_jax.data.tokenizer import TINY_TOKENIZER_PATH, PromptTokenizer
from priorvla_jax.sim.metaworld import env as env_lib
from priorvla_jax.sim.metaworld import scenes


@pytest.fixture(scope="module")
def request_():
    env = env_lib.MetaWorldEnv(env_lib.MetaWorldConfig(task="door-open", cameras=("corner", "gripper"), height=40,
                                                       width=56, scene=scenes.SceneConfig()))
    try:
        return env.reset(2)
    finally:
        env.close()


def test_inputs_map_cameras_state_and_prompt(request_):
    out = policies.get_policy("metaworld").inputs(request_)
    np.testing.assert_array_equal(out["images"]["base_0_rgb"], request_["images"]["corner"].transpose(1, 2, 0))
    np.testing.assert_array_equal(out["images"]["left_wrist_0_rgb"], request_["images"]["gripper"].transpose(1, 2, 0))
    assert not out["images"]["right_wrist_0_rgb"].any()
    assert out["image_masks"] == {"base_0_rgb": True, "left_wrist_0_rgb": True, "right_wrist_0_rgb": False}
    np.testing.assert_array_equal(out["state"], request_["state"])
    assert out["prompt"] == "Open a door with a revolving joint."


def test_wrist_camera_is_optional_and_base_required(request_):
    only_base = {**request_, "images": {"corner": request_["images"]["corner"]}}
    out = policies.get_policy("metaworld").inputs(only_base)
    assert out["image_masks"]["left_wrist_0_rgb"] is False
    with pytest.raises(DataKeyError, match="images/corner"):
        policies.get_policy("metaworld").inputs({**request_, "images": {"gripper": request_["images"]["gripper"]}})
    with pytest.raises(DataKeyError, match="unknown cameras.*cam_high"):
        policies.get_policy("metaworld").inputs({**request_, "images": {**request_["images"], "cam_high": 0}})
    with pytest.raises(DataShapeError, match=r"\[\.\.\., 4\]"):
        policies.get_policy("metaworld").inputs({**request_, "state": np.zeros(14, np.float32)})
    with pytest.raises(ValueError, match="base_camera"):
        policies.get_policy("metaworld", base_camera="gripper")


def test_pipeline_pads_actions_and_returns_them(request_):
    policy = policies.get_policy("metaworld")
    rng = np.random.default_rng(0)
    stats = {k: NormStats(mean=np.zeros(4), std=np.ones(4), q01=-np.ones(4) * 0.9, q99=np.ones(4) * 0.8)
             for k in ("state", "actions")}
    cfg = T.PipelineConfig(policy=policy, norm_stats=stats, tokenizer=PromptTokenizer(str(TINY_TOKENIZER_PATH), 64),
                           norm_mode="quantile")
    inputs, outputs = T.compose(T.input_transforms(cfg, repack=None)), T.compose(T.output_transforms(cfg))
    actions = rng.uniform(-1, 1, size=(16, 4)).astype(np.float32)
    sample = inputs({**request_, "actions": actions})
    assert sample["actions"].shape == (16, 32) and not sample["actions"][:, 4:].any()
    # No delta mask: the normalised actions are the quantile map of the raw ones (no state subtracted).
    np.testing.assert_allclose(sample["actions"][:, :4], (actions + 0.9) / (1.7 + 1e-6) * 2 - 1, rtol=1e-5)
    back = outputs({"actions": sample["actions"], "state": sample["state"]})["actions"]
    np.testing.assert_allclose(back, actions, atol=1e-5)
