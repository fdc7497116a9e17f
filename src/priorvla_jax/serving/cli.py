"""Command line of `serve_policy.py` (see docs/serving.md)."""

from __future__ import annotations

import argparse
import logging
import os
import sys

API_KEY_ENV = "PRIORVLA_SERVE_API_KEY"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="serve_policy.py",
        description="Serve a trained policy over openpi's websocket protocol (openpi-client works unchanged).",
    )
    p.add_argument("--config", required=True, help="training config name (python train.py --help lists them)")
    p.add_argument("--checkpoint", required=True, help="checkpoint directory holding params/ and assets/")
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8000, help="port (0: any free port, logged at start)")
    p.add_argument(
        "--api-key", default=None,
        help=f"require 'Authorization: Api-Key <KEY>' on every connection (default: ${API_KEY_ENV} if set)",
    )
    p.add_argument("--default-prompt", default=None, help="prompt for requests without one (default: the config's)")
    p.add_argument("--max-message-mb", type=float, default=32.0, help="largest request accepted, in MiB")
    p.add_argument("--num-steps", type=int, default=10, help="Euler steps of the flow-matching sampler")
    p.add_argument("--param-dtype", choices=("bfloat16", "float32"), default="bfloat16")
    p.add_argument("--max-batch", type=int, default=1, help="micro-batch up to this many concurrent requests")
    p.add_argument("--batch-timeout-ms", type=float, default=0.0, help="wait this long to fill a micro-batch")
    p.add_argument("--seed", type=int, default=0, help="seeds the noise of requests that carry no noise_seed")
    p.add_argument(
        "--debug", action="store_true",
        help="send tracebacks in error frames; verbose logs; tracebacks of start-up errors",
    )
    return p


def micro_batch_sizes(max_batch: int) -> tuple[int, ...]:
    """Compiled batch sizes: powers of two below max_batch, and max_batch."""
    sizes = {max_batch}
    b = 1
    while b < max_batch:
        sizes.add(b)
        b *= 2
    return tuple(sorted(sizes))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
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
        policy = Policy.from_checkpoint(
            args.config,
            args.checkpoint,
            num_steps=args.num_steps,
            param_dtype=args.param_dtype,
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
