"""Transparent huge pages for XLA's CPU buffers, through glibc's malloc.

XLA on the CPU allocates a step's large temporaries afresh every step; with the kernel's transparent huge pages
on `madvise` (the Debian default) each of them is faulted in 4 KiB at a time, which measured ~30% of a training
step here (perf: the kernel's page-fault path). glibc >= 2.35 reads `GLIBC_TUNABLES=glibc.malloc.hugetlb=1`
at process start and then madvises its heap for huge pages: the Meta-World base's step went from ~800 ms to
~480-530 ms on a 2-core machine (scripts/perf/training.py, docs/metaworld.md). The tunable is read only
when the process starts, so a script that wants it re-executes itself once with it set.
"""

from __future__ import annotations

import os
import sys

TUNABLE = "glibc.malloc.hugetlb=1"
# Set to 0 to run without re-executing (e.g. to measure the difference).
OPT_OUT_ENV_VAR = "PRIORVLA_HUGE_PAGES"


def with_tunable(value: str) -> str:
    """`GLIBC_TUNABLES` with the huge-page tunable added (other tunables kept; an explicit hugetlb one wins)."""
    parts = [p for p in value.split(":") if p]
    if any(p.startswith("glibc.malloc.hugetlb=") for p in parts):
        return ":".join(parts)
    return ":".join([*parts, TUNABLE])


def should_reexec(environ: dict[str, str], platform: str) -> bool:
    """Whether a process with `environ` on `platform` should re-execute itself with the tunable."""
    if not platform.startswith("linux") or environ.get(OPT_OUT_ENV_VAR) == "0":
        return False
    return with_tunable(environ.get("GLIBC_TUNABLES", "")) != environ.get("GLIBC_TUNABLES", "")


def reexec_with_huge_pages() -> None:
    """Re-executes this Python process once with the tunable set; returns at once if it is set already.

    Call it first thing in a script's `__main__` block, before any work (the process is replaced).
    """
    if not should_reexec(dict(os.environ), sys.platform):
        return
    env = dict(os.environ, GLIBC_TUNABLES=with_tunable(os.environ.get("GLIBC_TUNABLES", "")))
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], env)
