"""Errors a user fixes (a missing file, a config value, a checkpoint that does not fit the config).

Every such error class derives from `UserError` (and from the builtin it refines, so `except ValueError`
and friends keep working). The command-line entry points print a `UserError`, or a `FileNotFoundError`
(it names the file), as one message and exit with status 1; `--debug` shows the traceback. Anything else
is a bug and keeps its traceback.
"""

from __future__ import annotations

from collections.abc import Iterator
import contextlib
import difflib
import sys


class UserError(Exception):
    """The user's to fix; the message says what is wrong, where, and what to do."""


class SettingError(UserError, ValueError):
    """A setting (a flag, a config field) has a value it cannot take, or settings that do not go together."""


class UnknownNameError(UserError, KeyError):
    """No registered thing (model config, variant, ...) has this name; the message lists the closest."""

    def __str__(self) -> str:  # KeyError would repr() the message.
        return str(self.args[0]) if self.args else ""


def closest_names(name: str, choices, *, n: int = 3, cutoff: float = 0.3) -> list[str]:
    """The choices closest to a misspelt name (difflib), best first."""
    return difflib.get_close_matches(name, list(choices), n=n, cutoff=cutoff)


def unknown_name_message(kind: str, name: str, choices, *, n: int = 3, cutoff: float = 0.3, shown=None) -> str:
    """`unknown <kind> 'name'; closest: [...]`; when none is close, `shown` (default: all choices, sorted)."""
    close = closest_names(name, choices, n=n, cutoff=cutoff)
    return f"unknown {kind} {name!r}; closest: {close or (sorted(choices) if shown is None else shown)}"


# What the entry points report as one message.
REPORTED = (UserError, FileNotFoundError)


@contextlib.contextmanager
def reported_as_message(*, debug: bool, prog: str) -> Iterator[None]:
    """Within the block, a user's mistake becomes `<prog>: error: <message>` on stderr and SystemExit(1);
    with debug it propagates with its traceback."""
    try:
        yield
    except REPORTED as err:
        if debug:
            raise
        text = " ".join((str(err) or type(err).__name__).split())  # one line, whatever the message holds
        print(f"{prog}: error: {text} (--debug shows the traceback)", file=sys.stderr)
        raise SystemExit(1) from None


def run_cli(main, *, prog: str, then=None, **tyro_kwargs):
    """`tyro.cli(main)` (then `then(result)`, when `main` is a config class) with a user's mistake
    (UserError, FileNotFoundError) reported as one line and exit status 1, as every entry point reports it;
    `--debug` anywhere on the command line (taken out before tyro parses it) shows the traceback instead."""
    import tyro

    debug = "--debug" in sys.argv[1:]
    args = [a for a in sys.argv[1:] if a != "--debug"]
    with reported_as_message(debug=debug, prog=prog):
        result = tyro.cli(main, args=args, prog=prog, **tyro_kwargs)
        return then(result) if then is not None else result
