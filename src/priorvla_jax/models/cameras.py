"""The model's camera slots: openpi's pi0.5 image names, in token order.

Plain data, so that the light layers (`data/`, `policies/`) share it with the model without importing jax.
"""

MODEL_CAMERAS: tuple[str, ...] = ("base_0_rgb", "left_wrist_0_rgb", "right_wrist_0_rgb")
