"""Errors raised on bad data, each naming the key/file and what was expected.

`InvalidDataError` is the family of errors about the content of one request or dataset sample (a missing
key, a wrong shape or dtype, a prompt too long): the server answers those as the client's bad request;
any other exception while serving is the server's error. All are `UserError`s (one message on the command
line, see priorvla_jax.errors)."""

from __future__ import annotations

from priorvla_jax.errors import UserError


class InvalidDataError(UserError):
    """The content of a request or a dataset sample is malformed (the message names the key)."""


class DataKeyError(InvalidDataError, KeyError):
    """A required key is missing from a request, a dataset sample or a stats file."""

    def __str__(self) -> str:  # KeyError would repr() the message and add quotes around it.
        return str(self.args[0]) if self.args else ""


class DataShapeError(InvalidDataError, ValueError):
    """An array has the wrong shape (or number of dimensions)."""


class DataDtypeError(InvalidDataError, ValueError):
    """An array has a dtype the transform does not accept."""


class NormStatsError(UserError, ValueError):
    """A norm stats file is missing, malformed or does not fit the data (shorter than the data, NaN, ...)."""


class PromptTooLongError(InvalidDataError, ValueError):
    """A tokenised prompt is longer than `max_token_len` (openpi would silently cut the state off)."""


class DatasetNotFoundError(UserError, FileNotFoundError):
    """A LeRobot dataset is not where the config says (we never download at run time)."""


class TokenizerNotFoundError(UserError, FileNotFoundError):
    """The SentencePiece model file is not at the configured path."""


def as_array(value, *, key: str, where: str):
    """np.asarray(value), or DataShapeError naming the key when the value is no array (e.g. ragged lists)."""
    import numpy as np

    try:
        return np.asarray(value)
    except (ValueError, TypeError) as err:
        raise DataShapeError(f"{where}: {key!r} is not an array ({err})") from None
