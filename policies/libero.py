"""LIBERO (Franka in simulation), as openpi's LIBERO example client talks to it.

Request: "observation/image" [224, 224, 3] (base camera, HWC), "observation/wrist_image" (HWC),
"observation/state" [8] (eef pos 3, axis-angle 3, gripper 2), "prompt".
Model: base <- image, left wrist <- wrist image, right wrist missing (zeros, mask False).
Actions: 7 (already deltas in the dataset, so no delta mask); the model's output is cut to the first 7.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from priorvla_jax.data import policy_base as pb

STATE_DIM = 8
ACTION_DIM = 7
ASSET_ID = "libero"
# Keys of openpi's LeRobot conversion of LIBERO ("physical-intelligence/libero"); override per dataset.
DEFAULT_REPACK: tuple[tuple[pb.RequestPath, str], ...] = (
    (("observation/image",), "image"),
    (("observation/wrist_image",), "wrist_image"),
    (("observation/state",), "state"),
    (("actions",), "actions"),
    (("prompt",), "task"),
)


def state_and_actions(request: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray | None]:
    where = "libero request"
    state = pb.float_array(
        pb.get_path(request, ("observation/state",), where=where),
        key="observation/state", last_dim=STATE_DIM, where=where,
    )
    return state, pb.optional_actions(request, action_dim=ACTION_DIM, where=where)


def inputs(request: Mapping[str, Any]) -> dict:
    where = "libero request"
    state, actions = state_and_actions(request)
    images, masks = pb.assemble_cameras(
        {
            "base_0_rgb": pb.image_at(request, ("observation/image",), layout="auto", where=where),
            "left_wrist_0_rgb": pb.image_at(request, ("observation/wrist_image",), layout="auto", where=where),
        },
        where=where,
    )
    return pb.finish_sample(request, images, masks, state, actions, where=where)


def outputs(data: Mapping[str, Any]) -> dict:
    return {"actions": pb.model_actions(data, action_dim=ACTION_DIM, where="libero outputs")}


def make_policy(*, default_prompt: str | None = None, asset_id: str = ASSET_ID) -> pb.PolicySpec:
    return pb.PolicySpec(
        name="libero",
        state_dim=STATE_DIM,
        action_dim=ACTION_DIM,
        asset_id=asset_id,
        default_prompt=default_prompt,
        delta_mask=None,
        repack=DEFAULT_REPACK,
        state_and_actions=state_and_actions,
        inputs=inputs,
        outputs=outputs,
    )
