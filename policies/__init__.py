"""Robot policies: one module per embodiment (request dict in, model inputs out; model actions in, robot
actions out). The request keys are the ones openpi's example clients send, so those clients work unchanged.

    from policies import get_policy
    spec = get_policy("aloha", adapt_to_pi=True)

Importing this package registers every module's `make_policy` under its name with the data layer
(`priorvla_jax.data.policy_base.register_policy`), which is how a `DataConfig(policy="aloha")` finds it.
The registry imports this package at its first lookup, so no caller needs to import it first.
"""

from __future__ import annotations

from policies import aloha, droid, libero, metaworld
from priorvla_jax.data import policy_base
from priorvla_jax.data.policy_base import PolicySpec

_MODULES = {"libero": libero, "aloha": aloha, "droid": droid, "metaworld": metaworld}  # name -> module with `make_policy(**options)`
POLICY_NAMES: tuple[str, ...] = tuple(_MODULES)

for _name, _module in _MODULES.items():
    policy_base.register_policy(_name, _module.make_policy)


def get_policy(name: str, **options) -> PolicySpec:
    """Returns `policies.<name>.make_policy(**options)`; options are the module's keyword arguments."""
    return policy_base.make_policy(name, **options)
