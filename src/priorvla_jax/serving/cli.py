"""Command line of `serve_policy.py` (see docs/serving.md)."""

from __future__ import annotations

import dataclasses
import logging
import os
import sys
from typing import Literal

API_KEY_ENV = "PRIORVLA_SERVE_API_KEY"


@dataclasses.dataclass(frozen=True)
class ServeArgs:
    """Serve a trained policy over openpi's websocket protocol (openpi-client works unchanged)."""

    config: str  # training config name (python train.py --help lists them)
    checkpoint: str  # checkpoint directory holding params/ and assets/
    host: str = "127.0.0.1"  # interface to bind (127.0.0.1: this machine only)
    port: int = 8000  # port (0: any free port, logged at start)
    # Require 'Authorization: Api-Key <KEY>' on every connection (None: $PRIORVLA_SERVE_API_KEY if set).
    api_key: str | None = None
    default_prompt: str | None = None  # prompt for requests without one (None: the config's)
    max_message_mb: float = 32.0  # largest request accepted, in MiB
    num_steps: int = 10  # Euler steps of the flow-matching sampler
    # dtype the weights are served in (None: the checkpoint's own, its made.json's model dtype, else the config's)
    param_dtype: Literal["bfloat16", "float32"] | None = None
    max_batch: int = 1  # micro-batch up to this many concurrent requests
    batch_timeout_ms: float = 0.0  # wait this long to fill a micro-batch
    seed: int = 0  # seeds the noise of requests that carry no noise_seed
    debug: bool = False  # tracebacks in error frames and of start-up errors; verbose logs


def parse_args(argv: list[str] | None = None) -> ServeArgs:
    import tyro

    return tyro.cli(ServeArgs, args=argv, prog="serve_policy.py")


def micro_batch_sizes(max_batch: int) -> tuple[int, ...]:
    """Compiled batch sizes: powers of two below max_batch, and max_batch."""
    sizes = {max_batch}
    b = 1
    while b < max_batch:
        sizes.add(b)
        b *= 2
    return tuple(sorted(sizes))


def served_dtype(config_name: str, checkpoint: str) -> str:
    """The dtype a checkpoint is served in when --param-dtype is not given: the one it was trained in."""
    from priorvla_jax.training import made
    from priorvla_jax.training.config import get_config

    return made.checkpoint_dtype(get_config(config_name), checkpoint)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.debug else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
        force=True,
    )
    if not args.debug:
        for name in ("websockets", "absl", "jax._src.xla_bridge"):
            logging.getLogger(name).setLevel(logging.WARNING)
    if args.max_batch < 1:
        raise SystemExit("--max-batch must be >= 1")
    if args.max_message_mb <= 0:
        raise SystemExit("--max-message-mb must be > 0")
    api_key = args.api_key if args.api_key is not None else os.environ.get(API_KEY_ENV) or None

    from priorvla_jax.errors import reported_as_message
    from priorvla_jax.serving.policy import Policy
    from priorvla_jax.serving.server import MIB, PolicyServer

    # A wrong config name, checkpoint path or checkpoint: one message, exit status 1 (--debug: traceback).
    with reported_as_message(debug=args.debug, prog="serve_policy.py"):
        param_dtype = args.param_dtype or served_dtype(args.config, args.checkpoint)
        policy = Policy.from_checkpoint(
            args.config,
            args.checkpoint,
            num_steps=args.num_steps,
            param_dtype=param_dtype,
            default_prompt=args.default_prompt,
            seed=args.seed,
            batch_sizes=micro_batch_sizes(args.max_batch),
        )
    server = PolicyServer(
        policy,
        host=args.host,
        port=args.port,
        api_key=api_key,
        max_message_bytes=int(args.max_message_mb * MIB),
        max_batch=args.max_batch,
        batch_timeout_ms=args.batch_timeout_ms,
        debug=args.debug,
    )
    server.run()
    return 0
