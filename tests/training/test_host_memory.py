"""The huge-page tunable: how GLIBC_TUNABLES is extended, when a script re-executes, and that it really does."""

import os
import subprocess
import sys

from priorvla_jax.training import host_memory


def test_tunable_is_added_and_others_kept():
    assert host_memory.with_tunable("") == "glibc.malloc.hugetlb=1"
    assert host_memory.with_tunable("glibc.malloc.arena_max=2") == "glibc.malloc.arena_max=2:glibc.malloc.hugetlb=1"
    # A user's own hugetlb setting is theirs: never overridden, so no re-exec loop either.
    assert host_memory.with_tunable("glibc.malloc.hugetlb=0") == "glibc.malloc.hugetlb=0"


def test_reexec_only_on_linux_without_the_tunable_and_not_opted_out():
    assert host_memory.should_reexec({}, "linux")
    assert not host_memory.should_reexec({"GLIBC_TUNABLES": "glibc.malloc.hugetlb=1"}, "linux")
    assert not host_memory.should_reexec({}, "darwin")
    assert not host_memory.should_reexec({host_memory.OPT_OUT_ENV_VAR: "0"}, "linux")


def test_a_script_reexecutes_once_with_its_arguments_and_the_tunable(tmp_path):
    script = tmp_path / "probe.py"
    script.write_text(
        "import os, sys\n"
        "from priorvla_jax.training.host_memory import reexec_with_huge_pages\n"
        "print('start', flush=True)\n"
        "reexec_with_huge_pages()\n"
        "print(os.environ.get('GLIBC_TUNABLES'), sys.argv[1:])\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", host_memory.OPT_OUT_ENV_VAR)}
    out = subprocess.run([sys.executable, str(script), "--steps", "3"], env=env, capture_output=True, text=True,
                         check=True).stdout.splitlines()
    if sys.platform.startswith("linux"):
        # "start" twice: the first process, then the re-executed one, which does not re-execute again.
        assert out == ["start", "start", "glibc.malloc.hugetlb=1 ['--steps', '3']"]
    else:
        assert out == ["start", "None ['--steps', '3']"]
