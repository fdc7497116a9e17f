"""A 4-device CPU mesh (data x FSDP) against one device: the same losses, gradient norms and weights.
(Gradient accumulation against one batch: tests/training/test_training_step.py, gradient by gradient.)

Runs in a subprocess because the host-platform device count must be set before JAX starts."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import dataclasses, json, sys
    import jax, numpy as np
    from priorvla_jax.tiny_checkpoint import nondegenerate
    from priorvla_jax.training import config as C, sources, trainer

    out_dir = sys.argv[1]
    assert jax.device_count() == 4, jax.devices()
    base = C.get_config("priorvla_tiny")
    # Adam's first step is ~ lr * sign(g): where an exact gradient is zero (e.g. SigLIP's key bias, softmax
    # being shift-invariant) g is rounding noise and its sign differs between any two reduction orders.
    # eps = 1e-3 keeps the real optimiser but makes the update a smooth function of the gradient.
    base = dataclasses.replace(base, optimizer=dataclasses.replace(base.optimizer, eps=1e-3))
    params = nondegenerate(jax.jit(base.build_model().init)(jax.random.key(0)), seed=1)

    def run(name, devices=None, **kw):
        cfg = dataclasses.replace(base, exp_name=name, checkpoint_dir=out_dir, num_train_steps=2, log_interval=1,
                                  save_interval=1000, **kw)
        src = sources.SyntheticSource(cfg.base, cfg.loader.global_batch_size, seed=0, num_examples=16)
        r = trainer.train(cfg, source=src, params=params, progress=False, devices=devices, fsdp_min_size=64)
        state = r["state"]
        specs = sorted({str(x.sharding.spec) for x in state.trainable.values()})
        return {"losses": [m["loss"] for m in r["metrics"]], "grad_norms": [m["grad_norm"] for m in r["metrics"]],
                "params": {p: np.asarray(x).tolist() for p, x in state.trainable.items()}, "specs": specs}

    results = {
        "one_device": run("one", devices=jax.devices()[:1]),
        "mesh": run("mesh", fsdp_devices=2),
    }
    print(json.dumps(results))
    """
)


def _rel(a, b):
    a, b = __import__("numpy").asarray(a, float), __import__("numpy").asarray(b, float)
    return float(abs(a - b).max() / max(abs(b).max(), 1e-12))


def test_mesh_matches_one_device(tmp_path):
    script = tmp_path / "run.py"
    script.write_text(SCRIPT)
    # The script imports the repository's `scripts` package, as pytest's own pythonpath lets the tests do.
    repo = str(pathlib.Path(__file__).resolve().parents[2])
    pythonpath = os.pathsep.join(p for p in (repo, os.environ.get("PYTHONPATH", "")) if p)
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": pythonpath}
    proc = subprocess.run([sys.executable, str(script), str(tmp_path / "ckpt")], env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-4000:]
    results = json.loads(proc.stdout.strip().splitlines()[-1])
    one, mesh = results["one_device"], results["mesh"]
    assert any("fsdp" in s for s in mesh["specs"]), mesh["specs"]  # parameters really are sharded
    assert _rel(mesh["losses"], one["losses"]) <= 1e-5
    assert _rel(mesh["grad_norms"], one["grad_norms"]) <= 1e-5
    for path, x in one["params"].items():
        assert _rel(mesh["params"][path], x) <= 1e-5, path
