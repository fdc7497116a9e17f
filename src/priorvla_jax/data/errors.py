"""Errors raised on bad data, each naming the key/file and what was expected."""

from __future__ import annotations


class DataKeyError(KeyError):
    """A required key is missing from a request, a dataset sample or a stats file."""

    def __str__(self) -> str:  # KeyError would repr() the message and add quotes around it.
        return str(self.args[0]) if self.args else ""


class DataShapeError(ValueError):
    """An array has the wrong shape (or number of dimensions)."""


class DataDtypeError(ValueError):
    """An array has a dtype the transform does not accept."""


class NormStatsError(ValueError):
    """A norm stats file is malformed or does not fit the data (shorter than the data, NaN, ...)."""


class PromptTooLongError(ValueError):
    """A tokenised prompt is longer than `max_token_len` (openpi would silently cut the state off)."""


class DatasetNotFoundError(FileNotFoundError):
    """A LeRobot dataset is not where the config says (we never download at run time)."""


class TokenizerNotFoundError(FileNotFoundError):
    """The SentencePiece model file is not at the configured path."""


def require_key(mapping, key: str, *, where: str):
    """Returns mapping[key] or raises DataKeyError naming the key, where it was looked for and what is there."""
    try:
        return mapping[key]
    except KeyError:
        available = sorted(str(k) for k in mapping.keys())
        raise DataKeyError(f"{where}: missing key {key!r}; available keys: {available}") from None
