"""Speed and FLOPs: `sample_actions` of PriorVLA vs pi0.5, side by side in one process on the same config.

    python scripts/perf/model.py                                  # CPU, tiny config
    python scripts/perf/model.py --base pi05 --dtype bfloat16     # full size (a GPU session)

Reports, for each model: the median wall time of the jitted sampler (after warm-up), and FLOPs from XLA's
cost analysis, separately for the prefix pass (OBS [+ SQ] into the KV cache) and one denoising step (the
body of the Euler loop). Prints the PriorVLA / pi0.5 ratios. Absolute times are only meaningful on a GPU.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from priorvla_jax.models import model_configs, pi05, priorvla
from priorvla_jax.models.observation import Observation


def _observation(config: pi05.Pi05Config, batch: int) -> Observation:
    rng = np.random.default_rng(0)
    h, w = config.image_resolution
    mask = np.arange(config.max_token_len)[None] < config.max_token_len // 2
    return Observation(
        images={k: jnp.asarray(rng.uniform(-1, 1, (batch, h, w, 3)), jnp.float32) for k in config.camera_keys},
        image_masks={k: jnp.ones((batch,), bool) for k in config.camera_keys},
        tokenized_prompt=jnp.asarray(np.where(mask, 5, 0).repeat(batch, 0), jnp.int32),
        tokenized_prompt_mask=jnp.asarray(mask.repeat(batch, 0)),
    )


def _flops(compiled) -> float:
    analysis = compiled.cost_analysis()
    if isinstance(analysis, (list, tuple)):  # older jax returns one dict per device
        analysis = analysis[0]
    return float(analysis.get("flops", float("nan")))


def flop_counts(model, params, obs) -> dict:
    """XLA cost analysis of the prefix pass and of one denoising step (params may be abstract).

    XLA counts a loop body once, so this lowers the model with its layer loops unrolled."""
    model = type(model)(_unrolled(model.config))
    noise = jnp.zeros((obs.tokenized_prompt.shape[0], model_horizon(model), model_action_dim(model)), jnp.float32)
    prefill = jax.jit(model.prefill).lower(params, obs).compile()
    context = jax.eval_shape(model.prefill, params, obs)
    step = jax.jit(model.denoise_velocity).lower(params, context, noise, jnp.float32(1.0)).compile()
    return {"prefix_flops": _flops(prefill), "step_flops": _flops(step)}


def _unrolled(config):
    if isinstance(config, priorvla.PriorVLAConfig):
        return dataclasses.replace(config, base=dataclasses.replace(config.base, unroll_layers=True))
    return dataclasses.replace(config, unroll_layers=True)


def interleaved_times(samplers: dict, repeats: int) -> dict[str, list[float]]:
    """Times each warmed-up sampler once per round, alternating, so machine noise hits all alike."""
    for run in samplers.values():
        run().block_until_ready()  # warm-up (compile)
    times = {name: [] for name in samplers}
    for _ in range(repeats):
        for name, run in samplers.items():
            t0 = time.perf_counter()
            run().block_until_ready()
            times[name].append(time.perf_counter() - t0)
    return times


def model_horizon(model) -> int:
    return (model.config.base if isinstance(model, priorvla.PriorVLA) else model.config).action_horizon


def model_action_dim(model) -> int:
    return (model.config.base if isinstance(model, priorvla.PriorVLA) else model.config).action_dim


def main(
    base: str = "pi05_tiny",
    dtype: str | None = None,
    batch: int = 1,
    num_steps: int = 10,
    repeats: int = 10,
    n_sq: int = 32,
    n_mq: int = 16,
    n_aq: int = 16,
    json_out: str | None = None,
    flops_only: bool = False,
) -> None:
    """Speed and FLOPs: `sample_actions` of PriorVLA vs pi0.5, side by side in one process on the same config.

    Args:
        base: registered base model config (pi05_tiny on CPU, pi05 for full size).
        dtype: activation dtype override (bfloat16 for the full-size GPU measurement).
        batch: batch size.
        num_steps: Euler steps.
        repeats: timed repeats after warm-up (the median is reported).
        n_sq, n_mq, n_aq: PriorVLA query counts.
        json_out: also write the figures as JSON here.
        flops_only: skip timing; lower and compile on abstract parameters (full size on a CPU, no allocation).
    """
    jax.config.update("jax_default_matmul_precision", "highest" if dtype in (None, "float32") else "default")
    base_cfg = model_configs.get_model_config(base)
    if dtype is not None:
        base_cfg = dataclasses.replace(base_cfg, dtype=dtype)
    param_dtype = jnp.bfloat16 if base_cfg.dtype == "bfloat16" else None
    pv = priorvla.PriorVLA(priorvla.PriorVLAConfig(base=base_cfg, n_sq=n_sq, n_mq=n_mq, n_aq=n_aq))
    pi = pv.pi05
    def init(m):
        make = lambda k: pi05.cast_floating(m.init(k), param_dtype)
        return jax.eval_shape(make, jax.random.key(0)) if flops_only else jax.jit(make)(jax.random.key(0))

    obs = _observation(base_cfg, batch)
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), base {base}, dtype {base_cfg.dtype}, "
          f"batch {batch}, {num_steps} steps, median of {repeats}")
    models = {"pi05": pi, "priorvla": pv}
    params = {name: init(m) for name, m in models.items()}
    results = {name: flop_counts(m, params[name], obs) for name, m in models.items()}
    if not flops_only:
        noise = jnp.zeros((batch, base_cfg.action_horizon, base_cfg.action_dim), jnp.float32)
        samplers = {
            name: functools.partial(
                jax.jit(m.sample_actions, static_argnames="num_steps"), params[name], None, obs,
                num_steps=num_steps, noise=noise,
            )
            for name, m in models.items()
        }
        for name, t in interleaved_times(samplers, repeats).items():
            results[name].update(median_s=statistics.median(t), times_s=t)
    for name, r in results.items():
        timing = f"{r['median_s'] * 1e3:9.2f} ms" if "median_s" in r else "(not timed)"
        print(f"  {name:<9} sample_actions {timing}   prefix {r['prefix_flops'] / 1e9:10.3f} GFLOP"
              f"   one step {r['step_flops'] / 1e9:10.3f} GFLOP")
    keys = ("prefix_flops", "step_flops") if flops_only else ("median_s", "prefix_flops", "step_flops")
    ratio = {k: results["priorvla"][k] / results["pi05"][k] for k in keys}
    print("  ratio PriorVLA / pi0.5: " + ", ".join(f"{k} {v:.3f}" for k, v in ratio.items()))
    if json_out:
        with open(json_out, "w") as f:
            json.dump({"base": base, "dtype": base_cfg.dtype, "batch": batch, "num_steps": num_steps,
                       "device": jax.devices()[0].device_kind, "results": results, "ratio": ratio}, f, indent=2)


if __name__ == "__main__":
    import tyro  # imported here so that GPU machines without tyro can call main() directly

    tyro.cli(main, prog="perf/model.py")
