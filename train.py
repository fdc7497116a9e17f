"""Train PriorVLA or a pi0.5 baseline.

    python train.py <config> --exp-name X [--resume | --overwrite] [--dry-run] [--field.subfield value ...]
    python train.py --help             # lists the configs

A user's mistake (missing norm stats or dataset, a checkpoint that does not fit, clashing options) is one
message and exit status 1; --debug shows its traceback.

Multi-host: start one process per host with --multihost (jax.distributed.initialize() reads the
coordinator address, process count and id from JAX's environment variables or the cluster).
"""

from __future__ import annotations

import dataclasses
import difflib
import sys

from priorvla_jax.errors import reported_as_message
from priorvla_jax.training import config as _config


@dataclasses.dataclass(frozen=True)
class RunOptions:
    dry_run: bool = False  # print parameters per group (jax.eval_shape) and exit
    resume: bool = False  # continue from the latest checkpoint of <config>/<exp-name>
    overwrite: bool = False  # delete <config>/<exp-name> first
    multihost: bool = False  # call jax.distributed.initialize() first
    progress: bool = True  # show the progress bar
    debug: bool = False  # a user's mistake (missing file, bad option) shows its traceback, not one message


def _check_name(argv: list[str]) -> None:
    names = _config.names()
    if len(argv) > 1 and not argv[1].startswith("-") and argv[1] not in names:
        close = difflib.get_close_matches(argv[1], names, n=5, cutoff=0.4)
        sys.exit(f"error: unknown config {argv[1]!r}; closest: {', '.join(close) or '(none)'}\n"
                 f"run `python train.py --help` for the list of {len(names)} configs")


def main(argv: list[str] | None = None) -> None:
    import tyro

    argv = sys.argv if argv is None else argv
    _check_name(argv)
    configs = {name: (name, _config.get_config(name)) for name in _config.names()}
    # Split our own flags from the config's.
    own = {f"--{f.name.replace('_', '-')}" for f in dataclasses.fields(RunOptions)} | {"--no-progress", "--no-debug"}
    own_args = [a for a in argv[1:] if a.split("=")[0] in own]
    config_args = [a for a in argv[1:] if a.split("=")[0] not in own]
    options = tyro.cli(RunOptions, args=own_args)
    config = tyro.extras.overridable_config_cli(configs, args=config_args)
    with reported_as_message(debug=options.debug, prog="train.py"):
        if options.dry_run:
            from priorvla_jax.training.trainer import dry_run_report

            print(dry_run_report(config))
            return
        if options.multihost:
            import jax

            jax.distributed.initialize()
        from priorvla_jax.training.trainer import train

        result = train(config, resume=options.resume, overwrite=options.overwrite, progress=options.progress)
        print(f"done: step {result['step']}, checkpoints in {result['exp_dir']}")


if __name__ == "__main__":
    main()
