"""A user's mistake at an entry point is one line on stderr and exit status 1, never a traceback: the cases a
new user meets on the main job's path, run as the scripts' own `__main__` (in this process: cheap)."""

from __future__ import annotations

import json
import pathlib
import runpy
import socket

import pytest

ROOT = pathlib.Path(__file__).parents[1]


def run_main(monkeypatch, capsys, script: str, *args: str) -> tuple[int, list[str]]:
    """(exit status, stderr lines) of `python <script> <args>` run as __main__ here."""
    monkeypatch.setenv("PRIORVLA_HUGE_PAGES", "0")  # no re-exec of this process
    monkeypatch.setattr("sys.argv", [script, *args])
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        if script.startswith("-m "):
            runpy.run_module(script[3:], run_name="__main__", alter_sys=True)
        else:
            runpy.run_path(str(ROOT / script), run_name="__main__")
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    return exit_.value.code, err


def one_error_line(err: list[str], prog: str) -> str:
    errors = [line for line in err if line.startswith(f"{prog}: error: ")]
    assert len(errors) == 1 and "Traceback" not in "\n".join(err), err
    return errors[0]


def test_quickstart_with_a_config_of_another_benchmark(monkeypatch, capsys):
    code, err = run_main(monkeypatch, capsys, "scripts/quickstart.py", "--config-name", "priorvla_sim")
    assert code == 1
    assert "'priorvla_sim' is not a Meta-World config" in one_error_line(err, "quickstart.py")


def test_quickstart_rerun_with_other_steps_or_demos(monkeypatch, capsys, tmp_path):
    from priorvla_jax import grid as bm
    from scripts import quickstart

    out = tmp_path / "runs"
    bm.check_settings(quickstart.bench_config("priorvla_mw", 5, 600, 10, str(out)))  # a first run's record
    code, err = run_main(monkeypatch, capsys, "scripts/quickstart.py", "--out-dir", str(out), "--steps", "700")
    assert code == 1 and "['steps'] differ" in one_error_line(err, "quickstart.py")
    # Other demos per task against a demo folder made with 5: refused by the demo writer, before simulating.
    data = tmp_path / "easy"
    (tmp_path / "easy.staging").mkdir()
    (tmp_path / "easy.staging" / "settings.json").write_text(json.dumps({"benchmark": "metaworld", "num_episodes": 5}))
    code, err = run_main(monkeypatch, capsys, "scripts/quickstart.py", "--out-dir", str(tmp_path / "other"),
                         "--dataset-root", str(data), "--demos-per-task", "7")
    line = one_error_line(err, "quickstart.py")
    assert code == 1 and "was staged with other settings" in line and "num_episodes: 5" in line
    assert not data.exists()


def test_summary_of_a_training_config_and_of_an_unknown_name(monkeypatch, capsys):
    # A training config's name is what a user has at hand: it is counted, not a KeyError.
    monkeypatch.setattr("sys.argv", ["summary", "--config", "priorvla_mw"])
    runpy.run_module("priorvla_jax.summary", run_name="__main__", alter_sys=True)
    out = capsys.readouterr().out
    assert "training config: priorvla_mw" in out and "params trainable:" in out
    code, err = run_main(monkeypatch, capsys, "-m priorvla_jax.summary", "--config", "priorvla_mwx")
    line = one_error_line(err, "python -m priorvla_jax.summary")
    assert code == 1 and "unknown model config 'priorvla_mwx'" in line and "training config" in line


def test_evaluation_client_without_a_server(monkeypatch, capsys, tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code, err = run_main(monkeypatch, capsys, "scripts/evaluate.py", "--benchmark", "metaworld", "--port", str(port),
                         "--out-dir", str(tmp_path), "--connect-timeout", "0.5")
    assert code == 1
    assert f"no policy server at 127.0.0.1:{port} after 0 s" in one_error_line(err, "evaluate.py")
