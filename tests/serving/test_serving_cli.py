"""serve_policy.py's start-up errors: a user's mistake (unknown config, no checkpoint there, a checkpoint
of another config) is one message and exit status 1; --debug shows the traceback. No server is started."""

from __future__ import annotations

import pytest

from priorvla_jax.models.params_io import ParamMismatchError
from priorvla_jax.serving import cli


@pytest.fixture(autouse=True)
def _restore_logging():
    """cli.main configures the root logger (force=True) onto the captured stderr; undo it afterwards."""
    import logging

    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


def _fails_with_one_message(capsys, argv) -> str:
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    assert info.value.code == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and "--debug" in err
    return err


def test_unknown_checkpoint(tmp_path, capsys):
    missing = tmp_path / "no_such_checkpoint"
    err = _fails_with_one_message(capsys, ["--config", "priorvla_tiny", "--checkpoint", str(missing)])
    assert f"checkpoint directory not found: {missing}" in err
    with pytest.raises(FileNotFoundError):
        cli.main(["--config", "priorvla_tiny", "--checkpoint", str(missing), "--debug"])


def test_unknown_config(tmp_path, capsys):
    err = _fails_with_one_message(capsys, ["--config", "priorvla_tinny", "--checkpoint", str(tmp_path)])
    assert "unknown config 'priorvla_tinny'" in err and "priorvla_tiny" in err


def test_checkpoint_of_another_config(tmp_path, capsys):
    from priorvla_jax.tiny_checkpoint import write_random_checkpoint

    write_random_checkpoint("priorvla_tiny", tmp_path, seed=0)
    err = _fails_with_one_message(capsys, ["--config", "pi05_full_tiny", "--checkpoint", str(tmp_path)])
    assert "does not match the model's parameter tree" in err and "unexpected" in err
    with pytest.raises(ParamMismatchError):
        cli.main(["--config", "pi05_full_tiny", "--checkpoint", str(tmp_path), "--debug"])
