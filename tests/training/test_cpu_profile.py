"""The CPU profile summary joins trace events to the compiled HLO: categories by what an instruction is,
kinds by the JAX op it came from (forward, backward, optimiser), durations per step over XLA threads only."""

from __future__ import annotations

import gzip
import json

from priorvla_jax.training import cpu_profile

HLO = """HloModule jit_train_step

%fused_computation.1 (param_0: f32[4,8]) -> f32[8,4] {
  %param_0 = f32[4,8]{1,0} parameter(0)
  ROOT %transpose.1 = f32[8,4]{1,0} transpose(%param_0), dimensions={1,0}, metadata={op_name="jit(train_step)/transpose(jvp(Module))/layers/mlp/mul"}
}

ENTRY %main (p: f32[4,8]) -> f32[8,4] {
  %p = f32[4,8]{1,0} parameter(0)
  %dot.3 = f32[4,4]{1,0} dot(%p, %p), lhs_contracting_dims={1}, rhs_contracting_dims={1}, metadata={op_name="jit(train_step)/jvp(Module)/layers/mlp/mlp._dot/btd,df->btf/dot_general"}
  %add.4 = f32[4,8]{1,0} add(%p, %p), metadata={op_name="jit(train_step)/add"}
  ROOT %copy_fusion.2 = f32[8,4]{1,0} fusion(%p), kind=kLoop, calls=%fused_computation.1
}
"""


def _trace(tmp_path, events):
    folder = tmp_path / "plugins" / "profile" / "run"
    folder.mkdir(parents=True)
    meta = [{"ph": "M", "name": "thread_name", "pid": 1, "tid": t, "args": {"name": n}}
            for t, n in ((1, "tf_XLAEigen/1"), (2, "python"))]
    with gzip.open(folder / "host.trace.json.gz", "wt") as f:
        json.dump({"traceEvents": meta + events}, f)


def test_summary_groups_xla_thread_time_by_category_and_source(tmp_path):
    def x(name, dur, tid=1):
        return {"ph": "X", "name": name, "pid": 1, "tid": tid, "ts": 0, "dur": dur}

    _trace(tmp_path, [x("dot.3", 3000), x("dot.3", 1000), x("copy_fusion.2", 2000), x("add.4", 1000),
                      x("ThunkExecutor::Execute", 9000), x("dot.3", 50000, tid=2)])  # bookkeeping, a Python thread
    times = cpu_profile.trace_op_times(str(tmp_path))
    assert dict(times) == {"dot.3": 4000, "copy_fusion.2": 2000, "add.4": 1000}
    text = cpu_profile.summarise(times, HLO, steps=2)
    assert "3.5 ms / step" in text  # 7 ms over 2 steps
    assert "2.00 ms/step  57.1%  matmul (dot / YNNPACK fusion)" in text
    assert "1.00 ms/step  28.6%  elementwise fused with a transpose / copy" in text
    # The fusion has no metadata of its own: its kind comes from the computation it calls (a backward op).
    assert "bwd       llm    mlp/mul" in text
    assert "fwd       llm    mlp._dot/btd,df->btf" in text
    assert "opt/other        add" in text
