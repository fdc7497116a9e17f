"""Every command a user can type works from a fresh shell, outside the repository.

Each entry point (the scripts, train.py, serve_policy.py, the `python -m` modules) runs as a subprocess in a
fresh interpreter, in a temporary folder outside the repository, without PYTHONPATH: it finds the project
and its robot policies only as installed, with nothing imported for it first. Every one answers --help,
and every --flag a documented command uses is one its --help lists (train.py's config fields: from
`train.py <config> --help`, in this process); the commands that make and use a model also run for real, on
inputs made here, one feeding the next:

    a tiny simulated-ALOHA LeRobot dataset at data/tiny_aloha_sim (priorvla_tiny's default root)
    python -m priorvla_jax.data.compute_norm_stats --root ... --policy aloha   (issue 28's command)
    python -m priorvla_jax.data.compute_norm_stats --config priorvla_tiny      (the stats train.py reads)
    python train.py priorvla_tiny ... (2 steps)
    python serve_policy.py on the checkpoint it wrote: /healthz and one request over openpi's protocol
    python examples/serving_client.py and python scripts/evaluate.py (one short episode) against it

ENTRY_POINTS lists the entry points once: a command in README.md or docs/*.md whose script or module is
not in it, or a script of the repository that is not, fails the test. Every path of the repository the docs
name (`scripts/perf/gpu/model_full.sh`, `docs/perf_model_cpu.json`, an image link, ...) must exist: a moved
or removed file fails the test until its mentions follow.
"""

from __future__ import annotations

import concurrent.futures
import json
import os
import pathlib
import re
import signal
import subprocess
import sys

import numpy as np
import pytest

from tests.serving.conftest import ServerProcess

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = (REPO_ROOT / "README.md", *sorted((REPO_ROOT / "docs").glob("*.md")))

# Every entry point (a script's path in the repository, or a `-m` module) -> the test below that runs it for
# real, besides its --help (None: --help only).
ENTRY_POINTS: dict[str, str | None] = {
    "priorvla_jax.data.compute_norm_stats": "test_compute_norm_stats_root_and_policy",
    "train.py": "test_train_py_two_steps",
    "serve_policy.py": "test_serve_policy_healthz_and_one_request",
    "scripts/evaluate.py": "test_evaluate_one_short_episode",
    "examples/serving_client.py": "test_serving_client_example",
    "priorvla_jax.data.tiny_tokenizer": None,
    "priorvla_jax.sim.metaworld.prompt_tokenizer": None,
    "priorvla_jax.summary": None,
    "priorvla_jax.tiny_checkpoint": None,
    "scripts/perf/data.py": None,
    "scripts/perf/evaluation.py": None,
    "scripts/perf/model.py": None,
    "scripts/perf/serving.py": None,
    "scripts/perf/training.py": None,
    "scripts/libero/evaluate.py": None,
    "scripts/aloha/expert_success.py": None,
    "scripts/aloha/demos.py": None,
    "scripts/aloha/takeover_demos.py": None,
    "scripts/libero/demos.py": None,
    "scripts/metaworld/demos.py": None,
    "scripts/metaworld/expert_success.py": None,
    "scripts/metaworld/pretrain_base.py": None,
    "scripts/aloha/pretrain_base.py": None,
    "scripts/aloha/probe_policy.py": None,
    "scripts/quickstart.py": None,
    "scripts/render_mask.py": None,
    "scripts/grid.py": None,
    "scripts/upsample_run.py": None,
}
# Packages whose `python -m` commands are this project's (the docs also show pytest's, venv's, lerobot's).
OWN_PACKAGES = ("priorvla_jax", "policies")
# `python`, `python3`, `.venv/bin/python` followed by `-m module` or `path/to/script.py`.
COMMAND = re.compile(
    r"(?<![\w.-])(?:\S*/)?python(?:3(?:\.\d+)?)?\s+(?:-m\s+(?P<module>[\w.]+)|(?P<script>[\w./-]+\.py)\b)"
)
# XLA's CPU compiler at its lowest optimisation level: these runs check that the commands work, not their
# speed, and train.py's step compiles in ~12 s instead of ~50 s on 2 cores.
FAST_COMPILE_FLAGS = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
TIMEOUT_S = 600
TINY_CONFIG = "priorvla_tiny"
ASSET_ID = "trossen"  # priorvla_tiny's policy (aloha) keeps its stats under assets/trossen/
IMAGE_SIZE = 56  # priorvla_tiny's model input size
CAMERAS = ("cam_high", "cam_left_wrist", "cam_right_wrist")


# --- which entry points exist, and which the docs use ---


def documented_entry_points() -> dict[str, list[str]]:
    """{entry point: ["README.md:12", ...]} of the commands the README and docs/ show (this project's)."""
    found: dict[str, list[str]] = {}
    for doc in DOCS:
        for n, line in enumerate(doc.read_text().splitlines(), 1):
            for match in COMMAND.finditer(line):
                module, script = match.group("module"), match.group("script")
                if module is not None and module.split(".")[0] not in OWN_PACKAGES:
                    continue
                found.setdefault(module or script, []).append(f"{doc.relative_to(REPO_ROOT)}:{n}")
    return found


def repository_entry_points() -> set[str]:
    """The scripts a user can run (top level, scripts/, examples/) and the modules with a `__main__` block."""
    scripts = {p for pattern in ("*.py", "scripts/*.py", "scripts/*/*.py", "examples/*.py") for p in REPO_ROOT.glob(pattern)}
    modules = {
        ".".join(p.relative_to(root).with_suffix("").parts)
        for root in (REPO_ROOT / "src", REPO_ROOT)
        for package in OWN_PACKAGES
        for p in (root / package).rglob("*.py")
        if 'if __name__ == "__main__":' in p.read_text()
    }
    return {str(p.relative_to(REPO_ROOT)) for p in scripts} | modules


def test_every_documented_command_is_covered():
    documented = documented_entry_points()
    assert {"train.py", "serve_policy.py", "priorvla_jax.data.compute_norm_stats"} <= set(documented), (
        f"the docs' command lines were not found (did the pattern break?): {sorted(documented)}"
    )
    # The moved ones too (scripts/perf/, the tiny_checkpoint module): their commands are found, so checked below.
    assert {"scripts/perf/training.py", "scripts/perf/serving.py", "priorvla_jax.tiny_checkpoint"} <= set(documented)
    missing = {entry: where for entry, where in documented.items() if entry not in ENTRY_POINTS}
    assert not missing, f"documented commands this test does not run; add them to ENTRY_POINTS: {missing}"
    scripts = {entry: where for entry, where in documented.items() if entry.endswith(".py")}
    gone = {entry: where for entry, where in scripts.items() if not (REPO_ROOT / entry).is_file()}
    assert not gone, f"the docs run scripts that do not exist: {gone}"


def test_every_entry_point_of_the_repository_is_covered():
    entry_points = repository_entry_points()
    uncovered, gone = sorted(entry_points - set(ENTRY_POINTS)), sorted(set(ENTRY_POINTS) - entry_points)
    assert not uncovered, f"entry points this test does not run; add them to ENTRY_POINTS: {uncovered}"
    assert not gone, f"ENTRY_POINTS lists entry points the repository does not have: {gone}"
    fake = {entry: test for entry, test in ENTRY_POINTS.items() if test is not None and test not in globals()}
    assert not fake, f"ENTRY_POINTS names tests that do not exist: {fake}"


# --- the repository's paths the docs name ---

# Top-level folders whose files are committed (data/, checkpoints/, assets/ hold what commands write).
COMMITTED_FOLDERS = ("docs", "examples", "grid_results", "policies", "pretrained", "scripts", "src", "tests")
# A path into one of them (`../` from docs/ included), up to where it stops looking like a path; braces are
# alternatives (`docs/aloha_eval_{base,full}.json`), `*` a glob, `<...>` a placeholder (not checked).
REPO_PATH = re.compile(r"(?<![\w./-])(?:\.\./)?(?:" + "|".join(COMMITTED_FOLDERS) + r")/[\w./{},*<>-]*[\w}*>/]")
MARKDOWN_LINK = re.compile(r"\]\(([^)\s]+)\)")  # [text](target) and ![image](target)
# Paths the docs name in another project's checkout.
OTHER_PROJECTS = {"scripts/serve_policy.py": "docs/libero.md: openpi's own server, run in an openpi checkout"}


def alternatives(path: str) -> list[str]:
    """`a/{b,c}/d` -> [a/b/d, a/c/d] (nested and repeated braces too)."""
    match = re.search(r"\{([^{}]*)\}", path)
    if match is None:
        return [path]
    return [p for alt in match.group(1).split(",")
            for p in alternatives(path[: match.start()] + alt + path[match.end():])]


def documented_paths() -> list[tuple[str, str, str]]:
    """[("docs/grid.md:153", the text, the path it names, from the repository root)] of the repository paths
    README.md and docs/*.md name: in the text (from the repository root, `../` from docs/ as the root) and as
    link targets (from the doc's folder)."""
    out = []
    for doc in DOCS:
        for n, line in enumerate(doc.read_text().splitlines(), 1):
            named = [(m.group(0), REPO_ROOT / m.group(0).removeprefix("../")) for m in REPO_PATH.finditer(line)]
            named += [(m.group(1), doc.parent / m.group(1)) for m in MARKDOWN_LINK.finditer(line)
                      if "://" not in m.group(1) and not m.group(1).startswith("#")]
            for text, path in named:
                if "<" in text or text in OTHER_PROJECTS:
                    continue
                for alt in alternatives(str(path)):
                    out.append((f"{doc.relative_to(REPO_ROOT)}:{n}", text, os.path.relpath(os.path.normpath(alt), REPO_ROOT)))
    return out


def test_every_path_the_docs_name_exists():
    paths = documented_paths()
    names = {path for _, _, path in paths}
    # The reading above on known mentions: a script, a committed result, a brace, an image link from docs/.
    assert {"scripts/perf/gpu/model_full.sh", "docs/perf_model_cpu.json", "docs/aloha_eval_full.json",
            "grid_results/metaworld/report.png", "docs/images/aloha_scenes.png"} <= names, sorted(names)
    gone = [f"{where}: {text}" for where, text, path in paths
            if not (any(REPO_ROOT.glob(path)) if "*" in path else (REPO_ROOT / path).exists())]
    assert not gone, "the docs name files the repository does not have:\n" + "\n".join(gone)


# --- running commands as a user would ---


@pytest.fixture(scope="module")
def user_env(tmp_path_factory) -> dict[str, str]:
    """This environment without PYTHONPATH (the project is found as installed), compiling fast, headless.

    Where the environment writes no bytecode (PYTHONDONTWRITEBYTECODE), each of the ~30 fresh interpreters
    would compile torch's, lerobot's and JAX's sources again (~10 s each): they share one bytecode cache in
    a temporary folder instead (PYTHONPYCACHEPREFIX), which writes nothing into the venv or the repository.
    """
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if env.pop("PYTHONDONTWRITEBYTECODE", None):
        env["PYTHONPYCACHEPREFIX"] = str(tmp_path_factory.mktemp("pycache"))
    env["XLA_FLAGS"] = " ".join(filter(None, (env.get("XLA_FLAGS"), FAST_COMPILE_FLAGS)))
    env.setdefault("MUJOCO_GL", "egl")  # docs/aloha.md: headless rendering
    return env


def command_line(entry: str, *args: str) -> list[str]:
    """`python <repository>/<script> args` or `python -m <module> args`, with this venv's python."""
    target = [str(REPO_ROOT / entry)] if entry.endswith(".py") else ["-m", entry]
    return [sys.executable, *target, *args]


def run(entry: str, *args: str, cwd: pathlib.Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    """Runs one command to its end; a failure shows the command and the end of its output."""
    cmd = command_line(entry, *args)
    result = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert result.returncode == 0, (
        f"`{' '.join(cmd)}` in {cwd} exited with {result.returncode}\n"
        f"--- stdout ---\n{result.stdout[-3000:]}\n--- stderr ---\n{result.stderr[-5000:]}"
    )
    return result


@pytest.fixture(scope="module")
def outside(tmp_path_factory) -> pathlib.Path:
    """A user's working directory outside the repository."""
    path = tmp_path_factory.mktemp("user_dir")
    assert not path.resolve().is_relative_to(REPO_ROOT), f"{path} is inside the repository; use another --basetemp"
    return path


@pytest.fixture(scope="module")
def help_results(outside, user_env) -> dict[str, subprocess.CompletedProcess]:
    """`<entry point> --help` of every entry point, a few at a time (most of their time is imports)."""

    def one(entry: str) -> subprocess.CompletedProcess:
        return subprocess.run(command_line(entry, "--help"), cwd=outside, env=user_env, capture_output=True, text=True,
                              timeout=TIMEOUT_S)

    with concurrent.futures.ThreadPoolExecutor(max_workers=max(2, min(4, os.cpu_count() or 1))) as pool:
        return dict(zip(ENTRY_POINTS, pool.map(one, ENTRY_POINTS)))


@pytest.mark.parametrize("entry", list(ENTRY_POINTS))
def test_help(entry, help_results):
    result = help_results[entry]
    assert result.returncode == 0 and "usage" in result.stdout.lower(), (
        f"`{entry} --help` exited with {result.returncode}\n--- stdout ---\n{result.stdout[-2000:]}\n"
        f"--- stderr ---\n{result.stderr[-4000:]}"
    )


# --- the flags of every documented command ---

# Flags the docs show as a pattern, not as a flag to type.
PLACEHOLDER_FLAGS = {"--field.subfield": "docs/training.md's `train.py <config> ... [--field.subfield value ...]`"}
# Flags an entry point takes that its --help does not list, each checked to be in its source: the
# `--config NAME [--task TASK]` form and --debug compute_norm_stats.main reads before tyro parses the rest.
UNLISTED_FLAGS = {"priorvla_jax.data.compute_norm_stats": {"--config", "--task", "--debug"}}
# A command's config in the docs' patterns (`train.py <config> ...`, `train.py ... --multihost`): its flags
# are checked against this config's.
TRAIN_CONFIG_PLACEHOLDER = re.compile(r"<[^>]*>|\.\.\.")
REPRESENTATIVE_CONFIG = TINY_CONFIG
FLAG = re.compile(r"(?<![\w-])--[A-Za-z][\w.-]*")
# Where a command ends: a shell comment, `&&`, `||`, `;`, `&` (in the background); a pipe outside [...].
COMMAND_END = re.compile(r"\s#|&&|\|\||;|&")


def documented_command_lines() -> list[tuple[str, str, str]]:
    """[("README.md:57", entry point, the text after it)] of every command of this project the docs show: a
    code block's command with its `\\`-continued lines, an inline one (in backticks) up to its closing
    backtick on this line or a later one; up to the end of the command (COMMAND_END)."""
    out = []
    for doc in DOCS:
        lines = doc.read_text().splitlines()
        for n, line in enumerate(lines, 1):
            for match in COMMAND.finditer(line):
                module, script = match.group("module"), match.group("script")
                if module is not None and module.split(".")[0] not in OWN_PACKAGES:
                    continue
                inline = line[: match.start()].count("`") % 2 == 1
                text, following = line[match.end():], iter(lines[n:])
                if inline:
                    while "`" not in text and (more := next(following, None)) is not None:
                        text += " " + more
                    text = text.split("`")[0]
                else:
                    while text.rstrip().endswith("\\") and (more := next(following, None)) is not None:
                        text = text.rstrip()[:-1] + " " + more
                end = COMMAND_END.search(text)
                text = text[: end.start()] if end else text
                depth, cut = 0, len(text)
                for i, ch in enumerate(text):  # a pipe outside [...] (inside: alternatives, [--a | --b])
                    depth += {"[": 1, "]": -1}.get(ch, 0)
                    if ch == "|" and depth == 0:
                        cut = i
                        break
                out.append((f"{doc.relative_to(REPO_ROOT)}:{n}", module or script, text[:cut]))
    return out


def command_flags(text: str) -> list[str]:
    """The --flags of a command's arguments (`--name=value` as --name), in order."""
    return [flag.rstrip(".") for flag in FLAG.findall(text)]


def listed_flags(help_text: str) -> set[str]:
    """The flags an argparse or tyro --help lists: on each option's line (box borders stripped), the names
    before its description (`--out-dir STR  where ...`, `--resume, --no-resume`, `--data.dataset.root`)."""
    flags = set()
    for line in help_text.splitlines():
        line = line.strip().strip("│").strip()
        if line.startswith("-"):
            flags.update(FLAG.findall(re.split(r"\s{2,}", line)[0]))
    return flags


def entry_source(entry: str) -> pathlib.Path:
    if entry.endswith(".py"):
        return REPO_ROOT / entry
    parts = entry.split(".")
    for root in (REPO_ROOT / "src", REPO_ROOT):
        for path in (root.joinpath(*parts).with_suffix(".py"), root.joinpath(*parts, "__main__.py")):
            if path.is_file():
                return path
    raise AssertionError(f"no source for the module {entry}")


def train_config_help(config: str) -> str:
    """`train.py <config> --help`, in this process: the config's fields are flags of train.py's CLI only
    after a config name (help_results holds train.py's own --help)."""
    if config not in _TRAIN_HELP:
        import contextlib
        import importlib.util
        import io

        module = sys.modules.get("_train_py_cli")
        if module is None:
            spec = importlib.util.spec_from_file_location("_train_py_cli", REPO_ROOT / "train.py")
            module = importlib.util.module_from_spec(spec)
            sys.modules[spec.name] = module  # its dataclasses look their module up
            spec.loader.exec_module(module)
        out = io.StringIO()
        with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exited:
            module.main(["train.py", config, "--help"])
        assert exited.value.code in (0, None), f"train.py {config} --help exited with {exited.value.code}"
        _TRAIN_HELP[config] = out.getvalue()
    return _TRAIN_HELP[config]


_TRAIN_HELP: dict[str, str] = {}


def accepted_flags(entry: str, args: str, help_results) -> tuple[set[str], str]:
    """(the flags `entry args` may use, which --help listed them). train.py's: its own and, after a config
    name (the first argument, every flag of train.py itself being a switch), that config's fields."""
    flags = listed_flags(help_results[entry].stdout)
    unlisted = UNLISTED_FLAGS.get(entry, set())
    source = entry_source(entry).read_text()
    assert all(f'"{flag}"' in source for flag in unlisted), f"{entry} no longer reads {sorted(unlisted)} itself"
    flags |= unlisted
    if entry != "train.py":
        return flags, f"{entry} --help"
    first = args.split()[0] if args.split() else None
    if first is None or first.startswith("-"):
        return flags, "train.py --help"
    usage = help_results[entry].stdout.split("\n\n")[0]
    configs = set(re.findall(r"[\w-]+", usage.split("{", 1)[1].split("}", 1)[0])) if "{" in usage else set()
    if TRAIN_CONFIG_PLACEHOLDER.fullmatch(first):
        first = REPRESENTATIVE_CONFIG
    assert first in configs, f"train.py: the docs name the config {first!r}, which train.py --help does not list"
    return flags | listed_flags(train_config_help(first)), f"train.py {first} --help"


def test_command_lines_and_help_are_read_as_meant(help_results):
    """The parsing below on known lines: continued lines, inline commands over two lines, comments and
    alternatives; --help's flags with tyro's boxes, booleans and nested fields, and argparse's."""
    commands = {where: (entry, command_flags(text)) for where, entry, text in documented_command_lines()}
    lines = {where: flags for where, (entry, flags) in commands.items() if entry == "train.py"}
    assert any(flags[-2:] == ["--num-train-steps", "--save-interval"] for flags in lines.values()), lines
    assert any("--data.dataset.root" in flags for flags in lines.values()), lines
    assert any(flags == ["--exp-name", "--resume", "--overwrite", "--dry-run", "--field.subfield"]
               for flags in lines.values()), lines
    evaluate = [flags for entry, flags in commands.values() if entry == "scripts/evaluate.py"]
    assert ["--benchmark", "--checkpoint", "--out-dir", "--modes", "--seeds"] in evaluate, evaluate
    assert all("#" not in text and "`" not in text for _, _, text in documented_command_lines())
    top = listed_flags(help_results["train.py"].stdout)
    assert {"--help", "--resume", "--no-resume", "--progress", "--no-progress"} <= top, sorted(top)
    assert "--exp-name" not in top and "--help," not in top
    tiny = listed_flags(train_config_help(TINY_CONFIG))
    assert {"--exp-name", "--data.dataset.root", "--loader.global-batch-size", "--no-progress"} <= tiny
    assert {"--port", "--api-key", "--steps"} <= listed_flags(help_results["examples/serving_client.py"].stdout)
    assert "╭─ options" not in help_results["examples/serving_client.py"].stdout  # argparse: no `_` for `-`
    assert "╭─ options" in help_results["scripts/evaluate.py"].stdout
    assert "--no-such-flag" not in tiny | top


def test_every_documented_flag_is_listed_by_its_entry_point(help_results):
    """Every --flag of every documented command is one its entry point's --help lists (a renamed or removed
    flag fails); tyro CLIs take `_` for `-` in flag names too."""
    unknown = []
    for where, entry, text in documented_command_lines():
        flags, listed_by = accepted_flags(entry, text, help_results)
        tyro_cli = "╭─ options" in help_results[entry].stdout  # tyro's help (argparse's has no boxes)
        for flag in command_flags(text):
            if flag in PLACEHOLDER_FLAGS:
                continue
            if flag in flags or (tyro_cli and "--" + flag[2:].replace("_", "-") in flags):
                continue
            unknown.append(f"{where}: {flag} (not in `{listed_by}`)")
    assert not unknown, "documented flags the entry points do not take:\n" + "\n".join(unknown)


# --- real runs on small inputs ---


@pytest.fixture(scope="module")
def aloha_dataset(outside, lerobot_writer) -> pathlib.Path:
    """Two short episodes in scripts/aloha/demos.py's layout, at priorvla_tiny's default root under `outside`."""
    rng = np.random.default_rng(0)
    features = {
        **{f"observation.images.{c}": {"dtype": "image", "shape": (32, 32, 3), "names": ["height", "width", "channels"]}
           for c in CAMERAS},
        "observation.state": {"dtype": "float32", "shape": (14,), "names": None},
        "action": {"dtype": "float32", "shape": (14,), "names": None},
    }

    def frames(length: int):
        for _ in range(length):
            yield {
                **{f"observation.images.{c}": rng.integers(0, 256, (32, 32, 3), dtype=np.uint8) for c in CAMERAS},
                "observation.state": rng.normal(size=14).astype(np.float32),
                "action": rng.normal(size=14).astype(np.float32),
                "task": "transfer the cube",
            }

    return lerobot_writer(outside / "data" / "tiny_aloha_sim", "test/tiny_aloha_sim", 50, features,
                          (frames(n) for n in (12, 8)))


def norm_stats_dims(path: pathlib.Path) -> dict[str, int]:
    stats = json.loads(path.read_text())["norm_stats"]
    return {key: len(stats[key]["mean"]) for key in ("state", "actions")}


@pytest.mark.parametrize("where", ["outside", "repository root"])
def test_compute_norm_stats_root_and_policy(where, aloha_dataset, outside, user_env, tmp_path):
    """Issue 28's command: a dataset that no training config names yet, from either directory."""
    cwd = outside if where == "outside" else REPO_ROOT
    root = "data/tiny_aloha_sim" if where == "outside" else str(aloha_dataset)
    result = run("priorvla_jax.data.compute_norm_stats", "--root", root, "--policy", "aloha",
                 "--assets-dir", str(tmp_path / "ns"), cwd=cwd, env=user_env)
    written = tmp_path / "ns" / ASSET_ID / "norm_stats.json"
    assert result.stdout.strip().splitlines()[-1] == str(written)
    assert norm_stats_dims(written) == {"state": 14, "actions": 14}


@pytest.fixture(scope="module")
def config_norm_stats(aloha_dataset, outside, user_env) -> pathlib.Path:
    """`--config priorvla_tiny`: the stats of the config's own data, where train.py looks for them."""
    result = run("priorvla_jax.data.compute_norm_stats", "--config", TINY_CONFIG, cwd=outside, env=user_env)
    written = outside / "assets" / ASSET_ID / "norm_stats.json"
    assert (outside / result.stdout.strip().splitlines()[-1]).resolve() == written.resolve()
    return written


def test_compute_norm_stats_config(config_norm_stats):
    assert norm_stats_dims(config_norm_stats) == {"state": 14, "actions": 14}


@pytest.fixture(scope="module")
def trained_checkpoint(config_norm_stats, outside, user_env) -> pathlib.Path:
    """`train.py priorvla_tiny`, 2 steps; returns the step-2 checkpoint, relative to `outside`."""
    result = run("train.py", TINY_CONFIG, "--exp-name", "docs", "--num-train-steps", "2", "--save-interval", "2",
                 "--log-interval", "1", "--loader.global-batch-size", "2", "--no-progress", cwd=outside, env=user_env)
    exp_dir = outside / "checkpoints" / TINY_CONFIG / "docs"
    assert f"done: step 2, checkpoints in {exp_dir}" in result.stdout
    return pathlib.Path("checkpoints", TINY_CONFIG, "docs", "2")


def test_train_py_two_steps(trained_checkpoint, config_norm_stats, outside):
    step_dir = outside / trained_checkpoint
    assert (step_dir / "params").is_dir(), sorted(p.name for p in step_dir.iterdir())
    # The checkpoint carries the stats the run normalised with: the ones compute_norm_stats wrote.
    assert (step_dir / "assets" / ASSET_ID / "norm_stats.json").read_text() == config_norm_stats.read_text()


@pytest.fixture(scope="module")
def server(trained_checkpoint, outside, user_env):
    """`serve_policy.py --config priorvla_tiny --checkpoint <the trained step>` (port 0), stopped at the end."""
    process = ServerProcess("docs", TINY_CONFIG, trained_checkpoint, ["--param-dtype", "float32"], outside,
                            signal.SIGTERM, cwd=outside)
    process.start(user_env)
    try:
        yield process.wait_ready()
    finally:
        code = process.stop()
    assert code == 0, f"serve_policy.py exited with {code} on SIGTERM, expected 0:\n{process.log()[-3000:]}"


def test_serve_policy_healthz_and_one_request(server):
    status, body = server.healthz()
    assert (status, body.strip()) == (200, "OK")
    rng = np.random.default_rng(0)
    request = {
        "state": rng.uniform(-1, 1, 14).astype(np.float32),
        "images": {c: rng.integers(0, 256, (3, IMAGE_SIZE, IMAGE_SIZE), dtype=np.uint8) for c in CAMERAS},
        "prompt": "transfer the cube",
    }
    with server.connect() as client:
        assert client.metadata["config_name"] == TINY_CONFIG
        actions = np.asarray(client.infer(request)["actions"])
    assert actions.shape == (10, 14) and np.all(np.isfinite(actions)), actions.shape


def test_serving_client_example(server, outside, user_env):
    result = run("examples/serving_client.py", "--port", str(server.port), "--steps", "2", cwd=outside, env=user_env)
    assert "2 control steps" in result.stdout


def test_evaluate_one_short_episode(server, outside, user_env):
    out_dir = outside / "eval" / TINY_CONFIG
    result = run("scripts/evaluate.py", "--port", str(server.port), "--out-dir", str(out_dir.relative_to(outside)),
                 "--tasks", "transfer_cube", "--modes", "easy", "--seeds", "10000", "--max-steps", "20",
                 "--execute-steps", "10", "--height", str(IMAGE_SIZE), "--width", str(IMAGE_SIZE), cwd=outside,
                 env=user_env)
    assert re.search(r"transfer_cube\s+easy:\s+[01]/1\b", result.stdout), result.stdout
    assert (out_dir / "results.json").is_file(), sorted(p.name for p in out_dir.iterdir())
