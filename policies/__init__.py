"""Robot policies: one module per embodiment (request dict in, model inputs out; model actions in, robot
actions out). The request keys are the ones openpi's example clients send, so those clients work unchanged.

    from policies import get_policy
    spec = get_policy("aloha", adapt_to_pi=True)
"""

from __future__ import annotations

import importlib

from priorvla_jax.data.policy_base import PolicySpec

POLICY_NAMES: tuple[str, ...] = ("libero", "aloha", "droid")


def get_policy(name: str, **options) -> PolicySpec:
    """Returns `policies.<name>.make_policy(**options)`; options are the module's keyword arguments."""
    if name not in POLICY_NAMES:
        raise KeyError(f"unknown policy {name!r}; known policies: {list(POLICY_NAMES)} (see policies/template.py)")
    module = importlib.import_module(f"policies.{name}")
    return module.make_policy(**options)
