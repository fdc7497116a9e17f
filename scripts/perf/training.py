"""Speed and memory: one training step of PriorVLA vs pi0.5 full fine-tuning, side by side in one process.

    python scripts/perf/training.py                            # CPU: tiny configs, step-time ratio
    python scripts/perf/training.py --memory-only --base-config robotwin_standard --batch 32
                                                               # full size: compiled memory, no allocation
    python scripts/perf/training.py --loop                     # the whole training loop on the ALOHA demos:
                                                               # synchronous vs pipelined steps/s
    python scripts/perf/training.py --base-config mw --batch 32 --paths
                                                               # the CPU step: reference vs current code path,
                                                               # GFLOP/s next to the fp32 matmul rate
    python scripts/perf/training.py --base-config mw --batch 32 --profile /tmp/step_trace
                                                               # where the base's step time goes, by op
    python scripts/perf/training.py --loop --loop-configs pi05_mw_base priorvla_mw --loop-modes reference pipelined
                                                               # the Meta-World loops, reference vs current step

Loop: `trainer.train` on the real LeRobot pipeline (the pretraining demos, data/aloha_sim_hard_train, and
their norm stats) for pi05_sim_base (batch 32) and priorvla_sim (batch 16, random init: only speed is
measured), once with `pipelined_loop=False` (batches built between steps, metrics read every step) and once
pipelined, alternating, steps/s over the steps after the first log window (compilation excluded).

Step time: both train steps compiled, then timed alternately (median of repeats) on the same synthetic
batch. With `--paths` each model runs twice, on the reference code path (`cpu_fast_step=False`:
plain ops, scanned layers, the step before issue 44) and on the config's own, and a 2048 x 2048 float32 matmul is
timed in the same rotation; achieved GFLOP/s = FLOPs / step time, the FLOPs from XLA's cost analysis of
the step compiled with unrolled layers (the cost analysis counts a loop body once, so the scanned
program's own count is 2-3x short). Memory: ahead-of-time compilation of the full-size step on abstract inputs (`jax.eval_shape`
state, ShapeDtypeStruct batch; nothing is allocated) and XLA's memory analysis of the compiled program.
A CPU compile only approximates GPU memory (different fusion, no GPU allocator, bfloat16 computed in
float32): treat the figures as comparative. On the CPU it is compiled without XLA's CPU-only YNNPACK
fusions (`CPU_NO_YNN_FUSION`; `--cpu-ynn-fusion` keeps them).
"""

from __future__ import annotations

import dataclasses
import json
import os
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


def reference_path(cfg: config_lib.TrainConfig) -> config_lib.TrainConfig:
    """The train step as it was before issue 44's CPU changes: plain ops, scanned layers."""
    return dataclasses.replace(cfg, cpu_fast_step=False)


def step_flops(cfg: config_lib.TrainConfig, batch: int) -> float:
    """FLOPs of one train step: XLA's cost analysis of the step compiled with unrolled layers (abstract
    inputs, nothing allocated); the scanned program's count holds each loop body once."""
    if not cfg.cpu_fast_step:
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(
            cfg.model, base=dataclasses.replace(cfg.base, unroll_layers=True)))
    model = cfg.build_train_model()
    state, tx = trainer.init_state(cfg, model.param_shapes())
    data = sources.SyntheticSource(cfg.base, batch, seed=0, num_examples=batch).batch_at(0)
    spec = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), data)
    cost = jax.jit(trainer.make_train_step(cfg, model, tx)).lower(state, spec).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return float(cost["flops"])


MATMUL_N = 2048


def path_step_times(cfgs: dict[str, config_lib.TrainConfig], batch: int, repeats: int) -> dict[str, list[float]]:
    """{label: step times} of every config, plus "matmul": a MATMUL_N^2 float32 matmul timed in the same
    rotation (so the machine's load is shared alike); each config starts from the same weights."""
    runs = {}
    params = {}
    for label, cfg in cfgs.items():
        key = cfg.name
        if key not in params:
            params[key] = jax.jit(cfg.build_model().init)(jax.random.key(0))
        model = cfg.build_train_model()
        state, tx = trainer.init_state(cfg, jax.tree.map(jnp.copy, params[key]))
        step = jax.jit(trainer.make_train_step(cfg, model, tx), donate_argnums=0)
        data = jax.tree.map(jnp.asarray, sources.SyntheticSource(cfg.base, batch, seed=0).batch_at(0))
        state, metrics = step(state, data)  # compile + warm-up
        jax.block_until_ready(metrics)
        runs[label] = [step, state, data]
    a = jax.random.normal(jax.random.key(0), (MATMUL_N, MATMUL_N), jnp.float32)
    matmul = jax.jit(lambda x: x @ x)
    matmul(a).block_until_ready()
    times = {label: [] for label in [*runs, "matmul"]}
    for _ in range(repeats):
        for label, run in runs.items():
            t0 = time.perf_counter()
            run[1], metrics = run[0](run[1], run[2])
            jax.block_until_ready(metrics)
            times[label].append(time.perf_counter() - t0)
        for _ in range(3):  # three matmuls (~0.1 s) per rotation
            t0 = time.perf_counter()
            matmul(a).block_until_ready()
            times["matmul"].append(time.perf_counter() - t0)
    return times


def path_table(base_config: str, batch: int, repeats: int) -> dict:
    """Reference vs current code path of both models' train steps, with GFLOP/s and the matmul rate."""
    cfgs = {}
    for variant, cfg in _configs(base_config, batch).items():
        cfgs[f"{variant}/reference"] = reference_path(cfg)
        cfgs[f"{variant}/current"] = cfg
    flops = {label: step_flops(cfg, batch) for label, cfg in cfgs.items()}
    times = path_step_times(cfgs, batch, repeats)
    matmul_rate = 2 * MATMUL_N**3 / statistics.median(times.pop("matmul")) / 1e9
    print(f"  fp32 matmul {MATMUL_N}x{MATMUL_N}: {matmul_rate:.1f} GFLOP/s (median, timed between the steps)")
    out = {"matmul_gflops": matmul_rate, "steps": {}}
    print(f"  {'step':<22} {'GFLOP':>7} {'ms':>8} {'GFLOP/s':>8} {'of matmul':>9} {'speed-up':>8}")
    for label, ts in times.items():
        med = statistics.median(ts)
        rate = flops[label] / med / 1e9
        ref = statistics.median(times[label.split("/")[0] + "/reference"])
        out["steps"][label] = {"gflop": flops[label] / 1e9, "step_s": med, "gflops": rate, "of_matmul": rate / matmul_rate,
                               "speedup_vs_reference": ref / med, "times_s": ts}
        print(f"  {label:<22} {flops[label] / 1e9:7.2f} {med * 1e3:8.1f} {rate:8.1f} {rate / matmul_rate:9.1%} "
              f"{ref / med:7.2f}x", flush=True)
    return out


def profile_step(cfg: config_lib.TrainConfig, batch: int, trace_dir: str, steps: int = 5) -> str:
    """Traces `steps` train steps (jax.profiler, after a warm-up) and summarises where their time went
    (`training/cpu_profile.py`); the compiled HLO is written beside the trace as step.hlo.txt."""
    import pathlib

    from priorvla_jax.training import cpu_profile

    model = cfg.build_train_model()
    state, tx = trainer.init_state(cfg, jax.jit(model.init)(jax.random.key(0)))
    data = jax.tree.map(jnp.asarray, sources.SyntheticSource(cfg.base, batch, seed=0).batch_at(0))
    step = jax.jit(trainer.make_train_step(cfg, model, tx), donate_argnums=0).lower(state, data).compile()
    pathlib.Path(trace_dir).mkdir(parents=True, exist_ok=True)
    hlo = step.as_text()
    (pathlib.Path(trace_dir) / "step.hlo.txt").write_text(hlo)
    for _ in range(2):
        state, metrics = step(state, data)
    jax.block_until_ready(metrics)
    jax.profiler.start_trace(trace_dir)
    for _ in range(steps):
        state, metrics = step(state, data)
        jax.block_until_ready(metrics)
    jax.profiler.stop_trace()
    return cpu_profile.summarise(cpu_profile.trace_op_times(trace_dir), hlo, steps)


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


def _loop_config(name: str, batch: int, steps: int, warmup: int, mode: str, root: str | None, assets: str | None,
                 workers: int | None, worker_type: str | None, tmp: str) -> config_lib.TrainConfig:
    """mode: "sync" (synchronous loop), "pipelined" (the config's loop), "reference" (pipelined, on the
    reference step path). root / assets: None keeps the config's own dataset and norm stats."""
    from priorvla_jax.data.lerobot_source import DatasetSpec

    cfg = config_lib.get_config(name)
    if mode == "reference":
        cfg = reference_path(cfg)
    loader = dataclasses.replace(cfg.loader, global_batch_size=batch)
    if workers is not None:
        loader = dataclasses.replace(loader, num_workers=workers)
    if worker_type is not None:
        loader = dataclasses.replace(loader, worker_type=worker_type)
    data = dataclasses.replace(cfg.data, base_checkpoint_dir=None)
    if root is not None:
        data = dataclasses.replace(data, dataset=DatasetSpec(root=root))
    if assets is not None:
        data = dataclasses.replace(data, assets_dir=assets)
    return dataclasses.replace(cfg, data=data, loader=loader, pipelined_loop=mode != "sync", num_train_steps=warmup + steps,
                               log_interval=warmup, save_interval=10**9, checkpoint_dir=tmp, exp_name=mode,
                               ema_decay=cfg.ema_decay)


# Batch per config; the ALOHA pair reads the ALOHA pretraining demos (the --loop-root default), the Meta-World
# pair their own configs' datasets (the base's demos, the held-out tasks' Easy demos) unless --loop-root.
LOOP_CONFIGS = {"pi05_sim_base": 32, "priorvla_sim": 16, "pi05_mw_base": 32, "priorvla_mw": 32}
LOOP_MODES = ("sync", "pipelined", "reference")


def _missing_data_message(cfg: config_lib.TrainConfig) -> str | None:
    import pathlib

    root = pathlib.Path(cfg.data.dataset.root) if cfg.data.dataset.root else None
    if root is None or root.exists():
        return None
    how = {
        "data/metaworld_base": "python scripts/metaworld/demos.py --root data/metaworld_base --modes easy hard "
                               "--num-episodes 15 (the base's demos; scripts/metaworld/pretrain_base.py makes them too)",
        "data/metaworld_heldout_easy": "python scripts/quickstart.py (its first stage writes the held-out tasks' Easy demos)",
    }.get(str(root), "see docs/aloha.md and docs/metaworld.md for the script that writes it")
    return f"{cfg.name}: its dataset {root} is missing; make it with: {how}; or pass --loop-root"


def loop_throughput(steps: int, warmup: int, repeats: int, root: str | None, assets: str | None, workers: int | None,
                    worker_type: str | None, names: tuple[str, ...] = ("pi05_sim_base", "priorvla_sim"),
                    modes: tuple[str, ...] = ("sync", "pipelined")) -> dict:
    """{config: {mode: [steps/s]}} of whole training loops on real data, the modes alternating."""
    import tempfile

    out = {}
    for name in names:
        batch = LOOP_CONFIGS[name]
        sim_root = root if root is not None or not name.endswith("_sim") else config_lib.SIM_PRETRAIN_DATA
        sim_assets = assets if assets is not None or not name.endswith("_sim") else "assets/pi05_sim_base"
        with tempfile.TemporaryDirectory() as tmp:
            message = _missing_data_message(_loop_config(name, batch, steps, warmup, modes[0], sim_root, sim_assets,
                                                         workers, worker_type, tmp))
        if message:
            print("  " + message)
            out[name] = {"missing": message}
            continue
        params = jax.jit(config_lib.get_config(name).build_model().init)(jax.random.key(0))
        out[name] = {mode: [] for mode in modes}
        for _ in range(repeats):
            for mode in modes:
                with tempfile.TemporaryDirectory() as tmp:
                    cfg = _loop_config(name, batch, steps, warmup, mode, sim_root, sim_assets, workers, worker_type, tmp)
                    # A copy per run: the step donates the state, and with it the arrays it started from.
                    res = trainer.train(cfg, params=jax.tree.map(jnp.copy, params), progress=False, overwrite=True)
                rate = res["metrics"][-1]["steps_per_s"]
                out[name][mode].append(rate)
                print(f"  {name:<14} batch {batch:>2} {mode:<9} {rate:6.3f} steps/s", flush=True)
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
    loop_root: str | None = None,
    loop_assets: str | None = None,
    loop_workers: int | None = None,
    loop_worker_type: str | None = None,
    loop_configs: tuple[str, ...] = ("pi05_sim_base", "priorvla_sim"),
    loop_modes: tuple[str, ...] = ("sync", "pipelined"),
    remat: tuple[str, ...] = (),
    cpu_ynn_fusion: bool = False,
    paths: bool = False,
    profile: str | None = None,
    profile_reference: bool = False,
) -> None:
    """Speed and memory: one training step of PriorVLA vs pi0.5 full fine-tuning, side by side in one process.

    Args:
        base_config: the config-name suffix shared by `pi05_full_<x>` and `priorvla_<x>` (tiny, robotwin_standard).
        batch: global batch size (per device on one device).
        repeats: timed steps per model after warm-up.
        memory_only: skip timing; report compiled memory (use at full size).
        json_out: also write the figures as JSON here.
        loop: time the whole training loop on the ALOHA demos instead (synchronous vs pipelined).
        loop_steps: timed steps per loop run (after the warm-up window).
        loop_warmup: steps of the first log window (compilation), not timed.
        loop_root: the LeRobot dataset the loops read (default: the ALOHA pretraining demos for the ALOHA configs,
          each Meta-World config's own dataset).
        loop_assets: the folder with that dataset's norm stats (default: as loop_root's).
        loop_workers: loader workers (default: the configs').
        loop_worker_type: "thread" or "process" (default: the configs').
        loop_configs: which of pi05_sim_base (batch 32), priorvla_sim (batch 16), pi05_mw_base (32) and
          priorvla_mw (32) to run.
        loop_modes: which loops, alternating: "sync", "pipelined" (the config's own), "reference" (pipelined,
          on the reference step path: the step before issue 44).
        remat: with memory_only, compile both models under each of these remat policies ("none",
          "nothing_saveable", "dots_saveable"; every tower) instead of the configs' own, and print the table.
        cpu_ynn_fusion: with memory_only on the CPU, keep XLA's CPU YNNPACK fusions in the compiled program
          (off by default: a CPU-only fusion that inflates the estimate, see `CPU_NO_YNN_FUSION`).
        paths: time each model's step on the reference and the current code path, with achieved GFLOP/s
          next to the fp32 matmul rate measured in the same rotation.
        profile: trace 5 steps of `pi05_full_<base_config>` into this folder and print where their time went,
          by op category and source op (`training/cpu_profile.py`).
        profile_reference: with profile, trace the reference code path's step instead of the current one.
    """
    if loop:
        print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")
        unknown = set(loop_modes) - set(LOOP_MODES) or set(loop_configs) - set(LOOP_CONFIGS)
        if unknown:
            raise ValueError(f"unknown loop modes or configs {sorted(unknown)}; modes {LOOP_MODES}, configs {tuple(LOOP_CONFIGS)}")
        rates = loop_throughput(loop_steps, loop_warmup, repeats, loop_root, loop_assets, loop_workers, loop_worker_type,
                                loop_configs, loop_modes)
        result = {"loop_steps_per_s": rates, "workers": loop_workers, "worker_type": loop_worker_type,
                  "xla_flags": os.environ.get("XLA_FLAGS", "")}
        for name, r in rates.items():
            if "missing" in r:
                continue
            for mode in (m for m in ("sync", "reference") if m in r and "pipelined" in r):
                ratio = statistics.median(r["pipelined"]) / statistics.median(r[mode])
                result.setdefault("ratio", {}).setdefault(name, {})[f"pipelined/{mode}"] = ratio
                print(f"  {name}: pipelined / {mode} steps/s = {ratio:.2f}")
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
    if profile:
        cfg = _configs(base_config, batch)["pi05_full"]
        cfg = reference_path(cfg) if profile_reference else cfg
        print(f"pi05_full_{base_config}, batch {batch}, {'reference' if profile_reference else 'current'} path")
        print(profile_step(cfg, batch, profile))
        return
    if paths:
        print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), configs *_{base_config}, batch {batch}, "
              f"GLIBC_TUNABLES={os.environ.get('GLIBC_TUNABLES', '')!r}, XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")
        table = path_table(base_config, batch, repeats)
        if json_out:
            with open(json_out, "w") as f:
                json.dump({"base_config": base_config, "batch": batch, **table}, f, indent=2)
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
    from priorvla_jax.training.host_memory import reexec_with_huge_pages

    reexec_with_huge_pages()  # as train.py: the step times are those of the entry points

    run_cli(main, prog="perf/training.py")
