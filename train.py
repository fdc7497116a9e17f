"""Train PriorVLA or a pi0.5 baseline.

    python train.py <config> --exp-name X [--resume | --overwrite] [--dry-run] [--field.subfield value ...]
    python train.py --help             # lists the configs
    python train.py <config> --help    # every flag: this script's and the config's

A user's mistake (missing norm stats or dataset, a checkpoint that does not fit, clashing options) is one
message and exit status 1; --debug shows its traceback.

Multi-host: start one process per host with --multihost (jax.distributed.initialize() reads the
coordinator address, process count and id from JAX's environment variables or the cluster).
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Annotated

from priorvla_jax.errors import closest_names, reported_as_message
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
    """The config name (the first argument that is not a flag; all of this script's flags are switches)."""
    names = _config.names()
    name = next((a for a in argv[1:] if not a.startswith("-")), None)
    if name is not None and name not in names:
        close = closest_names(name, names, n=5, cutoff=0.4)
        sys.exit(f"error: unknown config {name!r}; closest: {', '.join(close) or '(none)'}\n"
                 f"run `python train.py --help` for the list of {len(names)} configs")


def _parse(args: list[str]) -> tuple[RunOptions, _config.TrainConfig]:
    """One tyro CLI: the config name is the subcommand; this script's flags and the config's fields (without
    a prefix) are all flags of it, so `train.py <config> --help` lists both."""
    import tyro

    configs = tyro.extras.subcommand_type_from_defaults(
        defaults={name: _config.get_config(name) for name in _config.names()},
        descriptions={name: name for name in _config.names()},
        prefix_names=False,
    )

    unprefixed = tyro.conf.arg(name="")
    Args = dataclasses.make_dataclass(  # built here: the config choices are the registry's names
        "Args",
        [("config", Annotated[configs, unprefixed]),
         ("run", Annotated[RunOptions, unprefixed], dataclasses.field(default=RunOptions()))],
        frozen=True,
    )
    parsed = tyro.cli(
        Args,
        args=args,
        prog="train.py",
        description=(__doc__ or "").split("\n\n")[0],
        # No subcommands for union types inside a config; flags before or after the config name alike.
        config=(tyro.conf.AvoidSubcommands, tyro.conf.CascadeSubcommandArgs),
    )
    return parsed.run, parsed.config


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv if argv is None else argv
    _check_name(argv)
    options, config = _parse(list(argv[1:]))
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
    from priorvla_jax.training.host_memory import reexec_with_huge_pages

    reexec_with_huge_pages()

    main()
