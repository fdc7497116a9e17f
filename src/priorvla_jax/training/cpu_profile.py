"""Where a compiled step's time goes on the CPU: a `jax.profiler` trace joined with the compiled HLO.

XLA's CPU runtime records one trace event per executed thunk (a fusion, a dot, a copy, ...) named after its
HLO instruction; the compiled program's text (`compiled.as_text()`) says what each instruction is (its op,
shape, the fused computation it calls) and, in its metadata, which JAX operation it came from. `summarise`
adds the events' durations (over all XLA threads, per step) by op category and by "kind": forward or
backward (JAX's `transpose(jvp(...))`) or neither (the optimiser), tower, and the source operation.
Used by `scripts/perf/training.py --profile` (docs/training.md).
"""

from __future__ import annotations

import collections
import dataclasses
import glob
import gzip
import json
import os
import re


@dataclasses.dataclass(frozen=True)
class Instruction:
    op: str  # the HLO opcode (fusion, dot, copy, while, ...)
    shape: str
    calls: str | None  # the fused computation a fusion calls
    source: str  # the JAX op_name of its metadata (or of its fused computation's first instruction)


_COMPUTATION = re.compile(r"^(?:ENTRY )?%(\S+) .*\{$")
_INSTRUCTION = re.compile(r"\s*(?:ROOT )?%(\S+) = (\S+?(?:\{[^}]*\})?) ([\w-]+)\(")


def parse_hlo(text: str) -> tuple[dict[str, Instruction], dict[str, list[str]]]:
    """The compiled HLO text -> ({instruction name: Instruction}, {computation name: its lines})."""
    comps: dict[str, list[str]] = {}
    current = None
    for line in text.splitlines():
        m = _COMPUTATION.match(line)
        if m:
            current = m.group(1)
            comps[current] = []
        elif line == "}":
            current = None
        elif current is not None:
            comps[current].append(line)
    inst = {}
    for lines in comps.values():
        for line in lines:
            m = _INSTRUCTION.match(line)
            if not m:
                continue
            calls = re.search(r"calls=%([^,\s]+)", line)
            meta = re.search(r'op_name="([^"]*)"', line)
            source = meta.group(1) if meta else ""
            if not source and calls:
                for inner in comps.get(calls.group(1), []):
                    meta = re.search(r'op_name="([^"]*)"', inner)
                    if meta:
                        source = meta.group(1)
                        break
            inst[m.group(1)] = Instruction(m.group(3), m.group(2), calls.group(1) if calls else None, source)
    return inst, comps


def trace_op_times(trace_dir: str) -> collections.Counter:
    """{HLO instruction name: total microseconds} over the XLA threads of the trace under trace_dir."""
    files = sorted(glob.glob(os.path.join(trace_dir, "plugins", "profile", "*", "*.trace.json.gz")))
    if not files:
        raise FileNotFoundError(f"no *.trace.json.gz under {trace_dir}/plugins/profile/")
    events = json.load(gzip.open(files[-1]))["traceEvents"]
    threads = {(e["pid"], e["tid"]): e["args"]["name"] for e in events
               if e.get("ph") == "M" and e.get("name") == "thread_name"}
    times: collections.Counter = collections.Counter()
    for e in events:
        if e.get("ph") != "X" or "XLA" not in threads.get((e["pid"], e["tid"]), ""):
            continue
        name = e["name"]
        # Runtime bookkeeping (the executor, thread-pool waits, thunk-end markers), not an instruction.
        if name.startswith(("ThunkExecutor", "SlinkyThreadPool", "ThreadpoolListener", "end: ")):
            continue
        times[name] += e.get("dur", 0)
    return times


def category(name: str, inst: dict[str, Instruction], comps: dict[str, list[str]]) -> str:
    i = inst.get(name)
    if i is None:
        return "other"
    body = " ".join(comps.get(i.calls or "", []))
    if i.op == "dot" or name.startswith(("ynn_fusion", "xnn_fusion")) or " dot(" in body or " convolution(" in body:
        return "matmul (dot / YNNPACK fusion)"
    if i.op == "convolution":
        return "convolution"
    if i.op == "fusion":
        if " transpose(" in body or " copy(" in body:
            return "elementwise fused with a transpose / copy"
        if " reduce(" in body:
            return "reduction"
        return "elementwise / slicing"
    return i.op


def kind(name: str, inst: dict[str, Instruction]) -> str:
    """"fwd|bwd|opt  tower  source op" from the instruction's JAX op_name."""
    i = inst.get(name)
    source = i.source if i else ""
    direction = "bwd" if "transpose(jvp" in source else ("fwd" if "jvp(" in source else "opt/other")
    cleaned = re.sub(r"jit\([^)]*\)/|transpose\(|jvp\(|\)|Module|closed_call/|while/body/|/dot_general|jit\(_where\)/", "",
                     source)
    parts = [p for p in cleaned.split("/") if p]
    siglip = {"Transformer", "embedding", "head", "encoderblock"}
    tower = "siglip" if siglip & set(parts) else ("llm" if any(p.startswith(("layers", "attn", "mlp", "pre_", "final_norm"))
                                                                 for p in parts) else "")
    op = re.sub(r"_\d+\b", "", "/".join(parts[-2:])) if parts else "(no metadata)"
    return f"{direction:<9} {tower:<6} {op}"


def summarise(times: collections.Counter, hlo_text: str, steps: int, top: int = 25) -> str:
    """The table of `times` (trace_op_times) per step: by category, by kind (the top ones)."""
    inst, comps = parse_hlo(hlo_text)
    total = sum(times.values())
    lines = [f"XLA op time, summed over threads: {total / 1e3 / steps:.1f} ms / step"]
    for title, key in (("by op category", lambda n: category(n, inst, comps)), ("by source op", lambda n: kind(n, inst))):
        grouped: collections.Counter = collections.Counter()
        for name, us in times.items():
            grouped[key(name)] += us
        lines.append(f"  {title}:")
        for k, us in grouped.most_common(top):
            lines.append(f"    {us / 1e3 / steps:8.2f} ms/step {100 * us / total:5.1f}%  {k}")
    return "\n".join(lines)
