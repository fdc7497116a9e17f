"""Benchmark: one training step of PriorVLA vs pi0.5 full fine-tuning, side by side in one process.

    python scripts/benchmark_training.py                       # CPU: tiny configs, step-time ratio
    python scripts/benchmark_training.py --memory-only --base-config robotwin_standard --batch 32
                                                               # full size: compiled memory, no allocation
    python scripts/benchmark_training.py --loop                # the whole training loop on the sim demos:
                                                               # synchronous vs pipelined steps/s

Loop: `trainer.train` on the real LeRobot pipeline (the pretraining demos, data/aloha_sim_hard_train, and
their norm stats) for pi05_sim_base (batch 32) and priorvla_sim (batch 16, random init: only speed is
measured), once with `pipelined_loop=False` (batches built between steps, metrics read every step) and once
pipelined, alternating, steps/s over the steps after the first log window (compilation excluded).

Step time: both train steps compiled, then timed alternately (median of repeats) on the same synthetic
batch. Memory: ahead-of-time compilation of the full-size step on abstract inputs (`jax.eval_shape`
state, ShapeDtypeStruct batch; nothing is allocated) and XLA's memory analysis of the compiled program.
A CPU compile only approximates GPU memory (different fusion, no GPU allocator, bfloat16 computed in
float32): treat the figures as comparative. On the CPU it is compiled without XLA's CPU-only YNNPACK
fusions (`CPU_NO_YNN_FUSION`; `--cpu-ynn-fusion` keeps them).
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import time

import jax
import jax.numpy as jnp

from priorvla_jax.training import config as config_lib
from priorvla_jax.training import sources, trainer


def _configs(base_config: str, batch: int, remat: str | None = None) -> dict[str, config_lib.TrainConfig]:
    out = {}
    for variant in ("pi05_full", "priorvla"):
        cfg = config_lib.get_config(f"{variant}_{base_config}")
        cfg = dataclasses.replace(cfg, loader=dataclasses.replace(cfg.loader, global_batch_size=batch))
        if remat is not None:
            base = dataclasses.replace(cfg.base, remat=remat)
            cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, base=base))
        out[variant] = cfg
    return out


def _step_and_state(cfg: config_lib.TrainConfig, params):
    model = cfg.build_model()
    state, tx = trainer.init_state(cfg, params)
    return jax.jit(trainer.make_train_step(cfg, model, tx), donate_argnums=0), state


def step_times(cfgs, batch: int, repeats: int) -> dict[str, list[float]]:
    runs = {}
    for name, cfg in cfgs.items():
        params = jax.jit(cfg.build_model().init)(jax.random.key(0))
        step, state = _step_and_state(cfg, params)
        data = jax.tree.map(jnp.asarray, sources.SyntheticSource(cfg.base, batch, seed=0).batch_at(0))
        state, metrics = step(state, data)  # compile + warm-up
        jax.block_until_ready(metrics)
        runs[name] = [step, state, data]
    times = {name: [] for name in runs}
    for _ in range(repeats):
        for name, run in runs.items():
            t0 = time.perf_counter()
            run[1], metrics = run[0](run[1], run[2])
            jax.block_until_ready(metrics)
            times[name].append(time.perf_counter() - t0)
    return times


# XLA's CPU backend (not the GPU's) fuses the elementwise work around matmuls into YNNPACK fusions, each of
# whose operands is materialised in full. Around the frozen VLM's MLP backward, which has no weight-gradient
# matmuls to split it, one such fusion holds 11 float32 [B*T, mlp_dim] operands (2 GiB each at batch 32)
# live at once: 16.5 GiB of PriorVLA's full-size temporaries, 3 GiB of full fine-tuning's. The memory
# estimate stands in for a GPU's, so it compiles without them unless asked (`cpu_ynn_fusion`).
CPU_NO_YNN_FUSION = {"xla_cpu_experimental_ynn_fusion_type": ""}


def compiled_memory(cfg: config_lib.TrainConfig, batch: int, cpu_ynn_fusion: bool = False) -> dict[str, float]:
    model = cfg.build_model()
    state, tx = trainer.init_state(cfg, model.param_shapes())  # abstract
    example = sources.SyntheticSource(
        dataclasses.replace(cfg.base, image_resolution=(14, 14)), batch, seed=0, num_examples=1
    ).batch_at(0)
    h, w = cfg.base.image_resolution
    spec = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), example)
    spec["images"] = {k: jax.ShapeDtypeStruct((batch, h, w, 3), jnp.float32) for k in cfg.base.camera_keys}
    spec["state"] = jax.ShapeDtypeStruct((batch, cfg.base.action_dim), jnp.float32)
    spec["tokenized_prompt"] = jax.ShapeDtypeStruct((batch, cfg.base.max_token_len), jnp.int32)
    spec["tokenized_prompt_mask"] = jax.ShapeDtypeStruct((batch, cfg.base.max_token_len), bool)
    spec["actions"] = jax.ShapeDtypeStruct((batch, cfg.base.action_horizon, cfg.base.action_dim), jnp.float32)
    spec["action_is_pad"] = jax.ShapeDtypeStruct((batch, cfg.base.action_horizon), bool)
    options = CPU_NO_YNN_FUSION if jax.default_backend() == "cpu" and not cpu_ynn_fusion else {}
    lowered = jax.jit(trainer.make_train_step(cfg, model, tx), donate_argnums=0).lower(state, spec)
    compiled = lowered.compile(compiler_options=options)
    m = compiled.memory_analysis()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost  # older jax: one dict per program
    gib = 2.0**30
    return {
        "tflops": float(cost.get("flops", float("nan"))) / 1e12,
        "arguments_gib": m.argument_size_in_bytes / gib,
        "outputs_gib": m.output_size_in_bytes / gib,
        "temp_gib": m.temp_size_in_bytes / gib,
        "aliased_gib": m.alias_size_in_bytes / gib,
        "peak_estimate_gib": (m.argument_size_in_bytes + m.output_size_in_bytes - m.alias_size_in_bytes + m.temp_size_in_bytes) / gib,
    }


def remat_table(base_config: str, batch: int, policies: tuple[str, ...], cpu_ynn_fusion: bool = False) -> dict:
    """{policy: {model: compiled memory + FLOPs}} for both models under each remat policy, printed as a table
    with PriorVLA / full fine-tuning ratios."""
    table = {}
    print(f"{'remat':<17} {'model':<10} {'args GiB':>9} {'temp GiB':>9} {'peak GiB':>9} {'TFLOPs':>8}")
    for policy in policies:
        cfgs = _configs(base_config, batch, policy)
        table[policy] = {name: compiled_memory(cfg, batch, cpu_ynn_fusion) for name, cfg in cfgs.items()}
        for name, m in table[policy].items():
            print(f"{policy:<17} {name:<10} {m['arguments_gib']:9.2f} {m['temp_gib']:9.2f} "
                  f"{m['peak_estimate_gib']:9.2f} {m['tflops']:8.2f}", flush=True)
        p, f = table[policy]["priorvla"], table[policy]["pi05_full"]
        print(f"{policy:<17} {'ratio':<10} {p['arguments_gib'] / f['arguments_gib']:9.2f} "
              f"{p['temp_gib'] / f['temp_gib']:9.2f} {p['peak_estimate_gib'] / f['peak_estimate_gib']:9.2f} "
              f"{p['tflops'] / f['tflops']:8.2f}", flush=True)
    return table


def _loop_config(name: str, batch: int, steps: int, warmup: int, pipelined: bool, root: str, assets: str,
                 workers: int | None, worker_type: str | None, tmp: str) -> config_lib.TrainConfig:
    from priorvla_jax.data.lerobot_source import DatasetSpec

    cfg = config_lib.get_config(name)
    loader = dataclasses.replace(cfg.loader, global_batch_size=batch)
    if workers is not None:
        loader = dataclasses.replace(loader, num_workers=workers)
    if worker_type is not None:
        loader = dataclasses.replace(loader, worker_type=worker_type)
    data = dataclasses.replace(cfg.data, dataset=DatasetSpec(root=root), base_checkpoint_dir=None, assets_dir=assets)
    return dataclasses.replace(cfg, data=data, loader=loader, pipelined_loop=pipelined, num_train_steps=warmup + steps,
                               log_interval=warmup, save_interval=10**9, checkpoint_dir=tmp,
                               exp_name=f"{'pipe' if pipelined else 'sync'}", ema_decay=cfg.ema_decay)


LOOP_CONFIGS = {"pi05_sim_base": 32, "priorvla_sim": 16}


def loop_throughput(steps: int, warmup: int, repeats: int, root: str, assets: str, workers: int | None,
                    worker_type: str | None, names: tuple[str, ...] = tuple(LOOP_CONFIGS)) -> dict:
    """{config: {"sync": [steps/s], "pipelined": [steps/s]}} of whole training loops on the sim demos."""
    import tempfile

    out = {}
    for name in names:
        batch = LOOP_CONFIGS[name]
        params = jax.jit(config_lib.get_config(name).build_model().init)(jax.random.key(0))
        out[name] = {"sync": [], "pipelined": []}
        for _ in range(repeats):
            for pipelined in (False, True):
                with tempfile.TemporaryDirectory() as tmp:
                    cfg = _loop_config(name, batch, steps, warmup, pipelined, root, assets, workers, worker_type, tmp)
                    # A copy per run: the step donates the state, and with it the arrays it started from.
                    res = trainer.train(cfg, params=jax.tree.map(jnp.copy, params), progress=False, overwrite=True)
                rate = res["metrics"][-1]["steps_per_s"]
                out[name]["pipelined" if pipelined else "sync"].append(rate)
                print(f"  {name:<14} batch {batch:>2} {'pipelined' if pipelined else 'sync':<9} {rate:6.3f} steps/s")
    return out


def main(
    base_config: str = "tiny",
    batch: int = 8,
    repeats: int = 10,
    memory_only: bool = False,
    json_out: str | None = None,
    loop: bool = False,
    loop_steps: int = 30,
    loop_warmup: int = 5,
    loop_root: str = config_lib.SIM_PRETRAIN_DATA,
    loop_assets: str = "assets/pi05_sim_base",
    loop_workers: int | None = None,
    loop_worker_type: str | None = None,
    loop_configs: tuple[str, ...] = tuple(LOOP_CONFIGS),
    remat: tuple[str, ...] = (),
    cpu_ynn_fusion: bool = False,
) -> None:
    """Benchmark: one training step of PriorVLA vs pi0.5 full fine-tuning, side by side in one process.

    Args:
        base_config: the config-name suffix shared by `pi05_full_<x>` and `priorvla_<x>` (tiny, robotwin_standard).
        batch: global batch size (per device on one device).
        repeats: timed steps per model after warm-up.
        memory_only: skip timing; report compiled memory (use at full size).
        json_out: also write the figures as JSON here.
        loop: benchmark the whole training loop on the sim demos instead (synchronous vs pipelined).
        loop_steps: timed steps per loop run (after the warm-up window).
        loop_warmup: steps of the first log window (compilation), not timed.
        loop_root: the LeRobot dataset the loops read.
        loop_assets: the folder with that dataset's `trossen/norm_stats.json`.
        loop_workers: loader workers (default: the configs').
        loop_worker_type: "thread" or "process" (default: the configs').
        loop_configs: which of pi05_sim_base (batch 32) and priorvla_sim (batch 16) to run.
        remat: with memory_only, compile both models under each of these remat policies ("none",
          "nothing_saveable", "dots_saveable"; every tower) instead of the configs' own, and print the table.
        cpu_ynn_fusion: with memory_only on the CPU, keep XLA's CPU YNNPACK fusions in the compiled program
          (off by default: a CPU-only fusion that inflates the estimate, see `CPU_NO_YNN_FUSION`).
    """
    if loop:
        import os

        print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")
        rates = loop_throughput(loop_steps, loop_warmup, repeats, loop_root, loop_assets, loop_workers, loop_worker_type,
                                loop_configs)
        result = {"loop_steps_per_s": rates, "workers": loop_workers, "worker_type": loop_worker_type,
                  "xla_flags": os.environ.get("XLA_FLAGS", "")}
        for name, r in rates.items():
            ratio = statistics.median(r["pipelined"]) / statistics.median(r["sync"])
            result.setdefault("ratio", {})[name] = ratio
            print(f"  {name}: pipelined / synchronous steps/s = {ratio:.2f}")
        if json_out:
            with open(json_out, "w") as f:
                json.dump(result, f, indent=2)
        return
    if remat:
        table = remat_table(base_config, batch, remat, cpu_ynn_fusion)
        if json_out:
            with open(json_out, "w") as f:
                json.dump({"base_config": base_config, "batch": batch, "cpu_ynn_fusion": cpu_ynn_fusion, "remat": table},
                          f, indent=2)
        return
    cfgs = _configs(base_config, batch)
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), configs *_{base_config}, batch {batch}")
    result: dict = {"base_config": base_config, "batch": batch, "device": jax.devices()[0].device_kind}
    if not memory_only:
        times = step_times(cfgs, batch, repeats)
        med = {k: statistics.median(v) for k, v in times.items()}
        for k, v in med.items():
            print(f"  {k:<10} train step {v * 1e3:9.2f} ms (median of {repeats})")
        print(f"  ratio PriorVLA / pi0.5 full FT step time: {med['priorvla'] / med['pi05_full']:.3f}"
              "  (paper: 5.6 h / 6.8 h = 0.82 on its GPUs)")
        result["step_time_s"] = med
        result["ratio"] = med["priorvla"] / med["pi05_full"]
        stats = jax.devices()[0].memory_stats() or {}
        if "peak_bytes_in_use" in stats:  # GPUs: the allocator's peak over both models' runs
            result["device_peak_gib"] = stats["peak_bytes_in_use"] / 2.0**30
            print(f"  device peak memory (both models in one process): {result['device_peak_gib']:.2f} GiB")
    else:
        mem = {name: compiled_memory(cfg, batch, cpu_ynn_fusion) for name, cfg in cfgs.items()}
        for name, m in mem.items():
            print(f"  {name:<10} " + ", ".join(f"{k} {v:.2f}" for k, v in m.items()))
        print(f"  ratio PriorVLA / pi0.5 full FT peak estimate: "
              f"{mem['priorvla']['peak_estimate_gib'] / mem['pi05_full']['peak_estimate_gib']:.3f}")
        result["memory_gib"] = mem
    if json_out:
        with open(json_out, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    from priorvla_jax.errors import run_cli

    run_cli(main, prog="benchmark_training.py")
