"""Token groups: the one table from which a model's sequence layout, RoPE positions and attention mask follow.

A pi0.5-style VLA is one transformer whose tokens are routed to experts (weight sets) but attend jointly.
Each token belongs to a group. pi0.5's table (`PI05_GROUPS` below), in full:

  group  expert  stage   RoPE position        attends to
  OBS    0       prefix  cumsum(valid) - 1    OBS
  ACT    1       step    P + i                OBS, ACT

with P the number of valid OBS tokens of the example and i the token's index in its group. PriorVLA's
six-group table is `priorvla.priorvla_groups` (printed in docs/architecture.md, "One table").

`stage` says when a group is computed: `prefix` groups do not depend on the noisy actions and run once per
sample into the KV cache; `step` groups run at every denoising step and read the cache. Within a stage the
groups are laid out in table order, which must keep each expert's groups contiguous and experts ascending
(the transformer concatenates tokens expert by expert).

The mask is `group_mask[group(q), group(k)] & valid[q] & valid[k]`: attention inside a group is
bidirectional, and padding / masked-camera tokens are never attended to (nor attend, as in openpi: such a
row gets uniform attention and its output is garbage that is never used).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

OBS = "OBS"  # the observation group (images + prompt): the only group with data-dependent positions


@dataclasses.dataclass(frozen=True)
class TokenGroup:
    name: str
    expert: int
    stage: Literal["prefix", "step"]
    # None: position = cumsum(valid) - 1 over the observation; an int o: position = P + o + j for token j,
    # with P the number of valid observation tokens of that example.
    position_offset: int | None
    attends: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class GroupTable:
    groups: tuple[TokenGroup, ...]

    def __post_init__(self):
        names = [g.name for g in self.groups]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate group names in {names}")
        if not self.groups or self.groups[0].name != OBS or self.groups[0].position_offset is not None:
            raise ValueError(f"the first group must be {OBS} with position_offset=None")
        for g in self.groups:
            if g.name != OBS and g.position_offset is None:
                raise ValueError(f"group {g.name}: only {OBS} has cumsum positions")
            for a in g.attends:
                if a not in names:
                    raise ValueError(f"group {g.name} attends to unknown group {a!r}")
                if g.stage == "prefix" and self.group(a).stage != "prefix":
                    raise ValueError(f"prefix group {g.name} may not attend to step group {a} (KV cache)")
        stages = [g.stage for g in self.groups]
        if stages != sorted(stages, key=("prefix", "step").index):
            raise ValueError(f"prefix groups must precede step groups, got {stages}")
        for stage in ("prefix", "step"):
            experts = [g.expert for g in self.groups if g.stage == stage]
            if experts != sorted(experts):
                raise ValueError(f"{stage} groups must be ordered by expert, got experts {experts}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(g.name for g in self.groups)

    def group(self, name: str) -> TokenGroup:
        for g in self.groups:
            if g.name == name:
                return g
        raise KeyError(f"no token group {name!r}; groups: {self.names}")

    def stage_groups(self, stage: str) -> tuple[TokenGroup, ...]:
        return tuple(g for g in self.groups if g.stage == stage)

    def group_mask(self) -> np.ndarray:
        """[G, G] bool: row group may attend to column group."""
        idx = {n: i for i, n in enumerate(self.names)}
        m = np.zeros((len(self.groups),) * 2, bool)
        for i, g in enumerate(self.groups):
            for a in g.attends:
                m[i, idx[a]] = True
        return m

    def readers_of(self, expert: int) -> bool:
        """Whether any group reads a group of this expert (else the expert need not run at all)."""
        own = {g.name for g in self.groups if g.expert == expert}
        return any(a in own for g in self.groups if g.expert != expert for a in g.attends)

    def without(self, *names: str) -> GroupTable:
        """The table with these groups removed (and removed from every `attends`)."""
        drop = set(names)
        return GroupTable(
            tuple(
                dataclasses.replace(g, attends=tuple(a for a in g.attends if a not in drop))
                for g in self.groups
                if g.name not in drop
            )
        )


@dataclasses.dataclass(frozen=True)
class Layout:
    """Static per-token layout of a sequence for given group lengths (numpy, shapes known at trace time)."""

    table: GroupTable
    lengths: tuple[tuple[str, int], ...]

    @property
    def length_of(self) -> dict[str, int]:
        return dict(self.lengths)

    def span(self, name: str) -> slice:
        start = 0
        for g in self.table.groups:
            n = self.length_of[g.name]
            if g.name == name:
                return slice(start, start + n)
            start += n
        raise KeyError(name)

    @property
    def num_tokens(self) -> int:
        return sum(n for _, n in self.lengths)

    def stage_span(self, stage: str) -> slice:
        spans = [self.span(g.name) for g in self.table.stage_groups(stage)]
        return slice(spans[0].start, spans[-1].stop) if spans else slice(0, 0)

    def group_ids(self) -> np.ndarray:
        return np.concatenate([np.full(n, i, np.int32) for i, (_, n) in enumerate(self.lengths)])


def make_layout(table: GroupTable, lengths: Mapping[str, int]) -> Layout:
    missing = set(table.names) - set(lengths)
    if missing:
        raise ValueError(f"lengths missing for token groups {sorted(missing)}")
    return Layout(table, tuple((n, int(lengths[n])) for n in table.names))


def positions(layout: Layout, obs_valid) -> jnp.ndarray:
    """obs_valid: [B, P] bool -> RoPE positions [B, T] int32 for the whole sequence."""
    obs_valid = jnp.asarray(obs_valid)
    p = jnp.sum(obs_valid, axis=-1, dtype=jnp.int32)[:, None]  # [B, 1]
    parts = []
    for g in layout.table.groups:
        n = layout.length_of[g.name]
        if g.position_offset is None:
            parts.append(jnp.cumsum(obs_valid, axis=-1, dtype=jnp.int32) - 1)
        else:
            parts.append(p + g.position_offset + jnp.arange(n, dtype=jnp.int32)[None, :])
    return jnp.concatenate(parts, axis=-1)


def attention_mask(layout: Layout, obs_valid) -> jnp.ndarray:
    """obs_valid: [B, P] bool -> attention mask [B, T, T] bool (query, key).

    Only observation tokens can be invalid; every query token of the other groups is valid.
    """
    obs_valid = jnp.asarray(obs_valid, bool)
    b = obs_valid.shape[0]
    rest = layout.num_tokens - obs_valid.shape[1]
    valid = jnp.concatenate([obs_valid, jnp.ones((b, rest), bool)], axis=-1)
    ids = layout.group_ids()
    allowed = layout.table.group_mask()[ids[:, None], ids[None, :]]  # [T, T] static
    return jnp.asarray(allowed)[None] & valid[:, :, None] & valid[:, None, :]


def tokens_per_expert(
    layout: Layout, stage: str, tokens: Mapping[str, jnp.ndarray], num_experts: int
) -> list[jnp.ndarray | None]:
    """Concatenates the stage's group tokens ([B, n_g, D_e] each) into per-expert inputs (None if unused)."""
    per_expert: list[list] = [[] for _ in range(num_experts)]
    for g in layout.table.stage_groups(stage):
        if layout.length_of[g.name]:
            per_expert[g.expert].append(tokens[g.name])
    return [jnp.concatenate(t, axis=1) if t else None for t in per_expert]


def split_outputs(
    layout: Layout, stage: str | Sequence[str], outputs: Sequence[jnp.ndarray | None], *, axis: int = 0
) -> dict[str, jnp.ndarray]:
    """Inverse of `tokens_per_expert`: per-expert outputs -> {group name: [B, n_g, D_e]}.

    stage: one stage, or several in the order their tokens were concatenated within each expert (a joint
      pass: ("prefix", "step")). axis: the batch axis (the token axis follows it; 1 for per-layer outputs
      [L, B, T, D])."""
    result, offsets = {}, {}
    for s in (stage,) if isinstance(stage, str) else stage:
        for g in layout.table.stage_groups(s):
            n = layout.length_of[g.name]
            if not n:
                continue
            start = offsets.get(g.expert, 0)
            result[g.name] = jax.lax.slice_in_dim(outputs[g.expert], start, start + n, axis=axis + 1)
            offsets[g.expert] = start + n
    return result


# pi0.5 itself: the observation and H action tokens read by the action expert (expert 1).
PI05_GROUPS = GroupTable(
    (
        TokenGroup(OBS, expert=0, stage="prefix", position_offset=None, attends=(OBS,)),
        TokenGroup("ACT", expert=1, stage="step", position_offset=0, attends=(OBS, "ACT")),
    )
)
