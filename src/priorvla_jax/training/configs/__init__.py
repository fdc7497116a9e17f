"""The registered training configs, one module per family (each lists its config names and a run command):

    base.py        the dataclasses (TrainConfig and its parts), the registry, shared pieces
    libero.py      LIBERO suites (paper Appendix B)
    robotwin.py    RoboTwin 2.0 tasks in three data regimes, the ablations
    real_robot.py  templates for a robot of your own
    tiny.py        tiny CPU configs (tests, speed measurements)
    aloha.py       the simulated-ALOHA base and its adaptations
    metaworld.py   the Meta-World base and its adaptations to held-out tasks

Importing this package registers them all; `priorvla_jax.training.config` is the usual way in.
"""

from priorvla_jax.training.configs import (  # noqa: F401  (register)
    aloha,
    base,  # noqa: F401  (the registry, which every family imports first)
    libero,
    metaworld,
    real_robot,
    robotwin,
    tiny,
)
