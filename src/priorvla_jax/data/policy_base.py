"""What every robot policy module in `policies/` provides, and the helpers they share.

A policy turns one *request* (the dict an openpi client sends, or a repacked dataset sample) into a
*policy sample*:

    {"images":      {"base_0_rgb", "left_wrist_0_rgb", "right_wrist_0_rgb"}: [H, W, 3] uint8,
     "image_masks": same keys: bool (False = camera missing, image is zeros),
     "state":       [..., state_dim] float32 (in the model's embodiment space),
     "actions":     [..., H, action_dim] float32   (training only),
     "prompt":      str                           (only when the request has one)}

and model actions ([H, >= action_dim], embodiment space, absolute) back into robot actions.

The numeric part (`state_and_actions`) is vectorised over leading batch axes, so that norm stats can be
computed over whole dataset columns without decoding a single image.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
import dataclasses
import importlib
from typing import Any

import numpy as np

from priorvla_jax.data.errors import DataDtypeError, DataKeyError, DataShapeError, as_array
from priorvla_jax.data.image_tools import to_hwc_uint8
from priorvla_jax.models.cameras import MODEL_CAMERAS  # noqa: F401  (policies read it here)

# A path into a nested request dict, e.g. ("images", "cam_high") or ("observation/state",).
RequestPath = tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """Everything train.py / serve_policy.py need to know about one embodiment.

    Attributes:
      name: policy module name ("libero", "aloha", ...).
      state_dim: native state dimension the policy emits.
      action_dim: native (robot) action dimension.
      asset_id: default folder under `assets/` holding this embodiment's norm_stats.json.
      default_prompt: used when a request has no prompt (None: a prompt is required downstream).
      delta_mask: per action dimension, True = trained as delta w.r.t. the state (None = no delta).
      repack: (request path, dataset key) pairs mapping a LeRobot dataset's keys to request keys;
        the default for the usual LeRobot conversion of this robot's data. Configs may override it.
      state_and_actions: request -> (state [..., state_dim], actions [..., H, action_dim] | None),
        vectorised; reads only the numeric request keys.
      inputs: request -> policy sample (see module docstring).
      outputs: {"actions": [H, >= action_dim]} -> {"actions": [H, action_dim]} robot actions.
      metadata: extra items sent in the server's metadata frame (e.g. ALOHA's reset_pose).
    """

    name: str
    state_dim: int
    action_dim: int
    asset_id: str
    default_prompt: str | None
    delta_mask: tuple[bool, ...] | None
    repack: tuple[tuple[RequestPath, str], ...]
    state_and_actions: Callable[[Mapping[str, Any]], tuple[np.ndarray, np.ndarray | None]]
    inputs: Callable[[Mapping[str, Any]], dict]
    outputs: Callable[[Mapping[str, Any]], dict]
    metadata: tuple[tuple[str, Any], ...] = ()


# The embodiments a DataConfig can name. The `policies/` package (next to src/, installed with this one)
# registers its modules when imported, and new embodiments may register more. The lookups below import it
# themselves, so every entry point (`python -m ...`, scripts, train.py, the server, a spawned worker) finds the
# shipped policies without its caller importing anything first. The import waits for the first lookup because
# `policies` imports this module: at import time it would be circular.
_POLICY_FACTORIES: dict[str, Callable[..., PolicySpec]] = {}
_SHIPPED_POLICIES_PACKAGE = "policies"


def _register_shipped_policies() -> None:
    """Imports `policies`, which registers every module in it (a no-op after the first call)."""
    try:
        importlib.import_module(_SHIPPED_POLICIES_PACKAGE)
    except ModuleNotFoundError as err:
        if err.name != _SHIPPED_POLICIES_PACKAGE:
            raise  # a policy module's own missing dependency: its message says which
        raise DataKeyError(
            f"the robot policies package {_SHIPPED_POLICIES_PACKAGE!r} (policies/ next to src/) is not importable;"
            " install the project with `pip install -e .` from the repository root"
        ) from err


def register_policy(name: str, factory: Callable[..., PolicySpec]) -> None:
    """Makes `make_policy(name, **options)` call `factory(**options)`."""
    existing = _POLICY_FACTORIES.get(name)
    if existing is not None and existing is not factory:
        raise ValueError(f"policy {name!r} is already registered (by {existing.__module__})")
    _POLICY_FACTORIES[name] = factory


def registered_policies() -> dict[str, Callable[..., PolicySpec]]:
    """{name: factory}, the shipped policies included: what a spawned worker process registers again
    (factories pickle by reference), so that policies registered at run time reach it too."""
    _register_shipped_policies()
    return dict(_POLICY_FACTORIES)


def make_policy(name: str, **options) -> PolicySpec:
    """The registered policy `name`, built with its keyword options."""
    _register_shipped_policies()
    if name not in _POLICY_FACTORIES:
        raise DataKeyError(
            f"unknown policy {name!r}; registered policies: {list(_POLICY_FACTORIES)} (a new embodiment: see"
            " policies/template.py)"
        )
    return _POLICY_FACTORIES[name](**options)


def make_bool_mask(*dims: int) -> tuple[bool, ...]:
    """openpi's `make_bool_mask`: (6, -1, 6, -1) -> six True, one False, six True, one False."""
    out: list[bool] = []
    for d in dims:
        out.extend([d > 0] * abs(d))
    return tuple(out)


def get_path(request: Mapping[str, Any], path: RequestPath, *, where: str) -> Any:
    """Looks up a nested key, raising DataKeyError naming the full path and what was there."""
    node: Any = request
    for i, key in enumerate(path):
        if not isinstance(node, Mapping) or key not in node:
            have = sorted(map(str, node.keys())) if isinstance(node, Mapping) else type(node).__name__
            raise DataKeyError(f"{where}: missing key {'/'.join(path[: i + 1])!r}; available: {have}")
        node = node[key]
    return node


def float_array(value: Any, *, key: str, last_dim: int | None, where: str) -> np.ndarray:
    """Validates a float vector (or batch of vectors) and returns it as float32.

    Accepts float32/float64 (any float). `last_dim`: required size of the last axis (None: any).
    """
    arr = as_array(value, key=key, where=where)
    if not np.issubdtype(arr.dtype, np.floating):
        raise DataDtypeError(f"{where}: {key!r} must be float32 or float64, got dtype {arr.dtype}")
    if arr.ndim == 0:
        raise DataShapeError(f"{where}: {key!r} must be a vector, got a scalar")
    if last_dim is not None and arr.shape[-1] != last_dim:
        raise DataShapeError(f"{where}: {key!r} must have shape [..., {last_dim}], got {arr.shape}")
    return arr.astype(np.float32)


def optional_actions(request: Mapping[str, Any], *, action_dim: int, where: str) -> np.ndarray | None:
    """Training requests carry "actions" [..., H, action_dim]; inference requests do not."""
    if "actions" not in request:
        return None
    actions = float_array(request["actions"], key="actions", last_dim=action_dim, where=where)
    if actions.ndim < 2:
        raise DataShapeError(f"{where}: 'actions' must have shape [..., H, {action_dim}], got {actions.shape}")
    return actions


def decode_prompt(value: Any, *, where: str) -> str:
    """A prompt may arrive as str, bytes (utf-8), or a 0-d numpy str/bytes array."""
    if isinstance(value, np.ndarray):
        if value.ndim != 0:
            raise DataShapeError(f"{where}: 'prompt' must be a single string, got array of shape {value.shape}")
        value = value.item()
    if isinstance(value, bytes):
        try:
            return value.decode("utf-8")
        except UnicodeDecodeError as err:
            raise DataDtypeError(f"{where}: 'prompt' bytes are not valid utf-8: {err}") from None
    if isinstance(value, str):
        return value
    raise DataDtypeError(f"{where}: 'prompt' must be str or bytes, got {type(value).__name__}")


def assemble_cameras(
    sources: Mapping[str, np.ndarray | None], *, where: str
) -> tuple[dict[str, np.ndarray], dict[str, bool]]:
    """Builds the three model cameras from {model camera: HWC uint8 image or None}.

    The base camera is required; a missing (None / absent) camera is a zero image of the base camera's
    shape with mask False.
    """
    base = sources.get("base_0_rgb")
    if base is None:
        raise DataKeyError(f"{where}: the base camera (model key 'base_0_rgb') is required")
    images: dict[str, np.ndarray] = {}
    masks: dict[str, bool] = {}
    for cam in MODEL_CAMERAS:
        img = sources.get(cam)
        if img is None:
            images[cam] = np.zeros_like(base)
            masks[cam] = False
        else:
            images[cam] = img
            masks[cam] = True
    return images, masks


def image_at(request: Mapping[str, Any], path: RequestPath, *, layout: str, where: str) -> np.ndarray:
    """Required camera image at `path`, converted to HWC uint8."""
    return to_hwc_uint8(get_path(request, path, where=where), key="/".join(path), layout=layout)


def finish_sample(
    request: Mapping[str, Any],
    images: dict[str, np.ndarray],
    masks: dict[str, bool],
    state: np.ndarray,
    actions: np.ndarray | None,
    *,
    where: str,
) -> dict:
    """Assembles the policy sample dict; copies the (decoded) prompt if the request has one."""
    sample: dict[str, Any] = {"images": images, "image_masks": masks, "state": state}
    if actions is not None:
        sample["actions"] = actions
    if "prompt" in request and request["prompt"] is not None:
        sample["prompt"] = decode_prompt(request["prompt"], where=where)
    return sample


def model_actions(data: Mapping[str, Any], *, action_dim: int, where: str) -> np.ndarray:
    """Validates model output actions [..., H, >= action_dim] and cuts them to the robot's dims."""
    if "actions" not in data:
        raise DataKeyError(f"{where}: missing key 'actions' in the model output")
    actions = np.asarray(data["actions"])
    if actions.ndim < 2 or actions.shape[-1] < action_dim:
        raise DataShapeError(
            f"{where}: model 'actions' must have shape [..., H, >= {action_dim}], got {actions.shape}"
        )
    return np.asarray(actions[..., :action_dim], dtype=np.float32)
