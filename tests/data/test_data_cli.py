"""`python -m priorvla_jax.data.compute_norm_stats`: a user's mistake is one message and exit status 1;
--debug shows the traceback."""

from __future__ import annotations

import pytest

from priorvla_jax.data import compute_norm_stats
from priorvla_jax.data.errors import DatasetNotFoundError


def test_missing_dataset_and_unknown_config(tmp_path, capsys):
    argv = ["--root", str(tmp_path / "nothing"), "--policy", "libero", "--action-horizon", "10"]
    with pytest.raises(SystemExit) as info:
        compute_norm_stats.main(argv)
    err = capsys.readouterr().err
    assert info.value.code == 1 and "Traceback" not in err and "--debug" in err
    assert f"no LeRobot dataset at {tmp_path / 'nothing'}" in err
    with pytest.raises(DatasetNotFoundError):
        compute_norm_stats.main([*argv, "--debug"])
    with pytest.raises(SystemExit) as info:
        compute_norm_stats.main(["--config", "priorvla_tinny"])
    assert info.value.code == 1 and "unknown config 'priorvla_tinny'" in capsys.readouterr().err
