"""training/export.py replaces only an earlier export: a user's folder named as the output survives."""

from __future__ import annotations

import json

import pytest

from priorvla_jax.errors import UserError
from priorvla_jax.training import export


def _step(tmp_path, value: bytes):
    step = tmp_path / "run" / "100"
    (step / "params").mkdir(parents=True)
    (step / "params" / "blob").write_bytes(value)
    (step / "assets" / "x").mkdir(parents=True)
    (step / "assets" / "x" / "norm_stats.json").write_text("{}")
    return step


def test_export_replaces_an_earlier_export_but_not_a_users_folder(tmp_path):
    step = _step(tmp_path, b"first")
    out = tmp_path / "base"
    export.export(step, out, {"recipe": 1})
    assert (out / "params" / "blob").read_bytes() == b"first" and json.loads((out / "made.json").read_text()) == {
        "recipe": 1}
    (step / "params" / "blob").write_bytes(b"second")
    export.export(step, out, {"recipe": 2})  # an earlier export: replaced
    assert (out / "params" / "blob").read_bytes() == b"second"

    mine = tmp_path / "mine"
    (mine / "params").mkdir(parents=True)
    (mine / "params" / "my_weights").write_bytes(b"precious")
    with pytest.raises(UserError, match=f"{mine} exists and is not an earlier export") as err:
        export.export(step, mine, {"recipe": 3})
    assert isinstance(err.value, FileExistsError)
    assert sorted(p.name for p in mine.rglob("*")) == ["my_weights", "params"]
    assert (mine / "params" / "my_weights").read_bytes() == b"precious"
    assert not (tmp_path / ".mine.tmp").exists()  # refused before anything was written
