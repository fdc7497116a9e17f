"""Prompt tokenisation as pi0.5 does it (docs/data.md, "Tokeniser"), with a local SentencePiece model.

Two prompt formats:
  * with discrete state (`discrete_state_input=True`, pi0.5's default): the normalised state at its native
    dimension is discretised into 256 bins, `np.digitize(x, np.linspace(-1, 1, 257)[:-1]) - 1` (no clipping,
    so values below -1 give -1), and the text is
        "Task: <cleaned prompt>, State: <ints joined by ' '>;\\nAction: "
    encoded with BOS.
  * without: encode(<cleaned prompt>, BOS) + encode("\\n").
"Cleaned" = stripped, with '_' and newlines replaced by spaces. Tokens are right-padded with 0 to
`max_token_len`; a prompt longer than that is an error (openpi truncates silently, cutting off the state).

The SentencePiece model is never downloaded: it is looked up at the configured path, then
$PRIORVLA_PALIGEMMA_TOKENIZER, then openpi's cache location.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import pathlib

import numpy as np

from priorvla_jax.data.errors import PromptTooLongError, TokenizerNotFoundError

TOKENIZER_ENV_VAR = "PRIORVLA_PALIGEMMA_TOKENIZER"
# Where openpi caches the file it downloads from gs://big_vision/paligemma_tokenizer.model.
OPENPI_CACHE_PATH = pathlib.Path("~/.cache/openpi/big_vision/paligemma_tokenizer.model")
# The small model committed with the project for tiny and simulation configs (see tiny_tokenizer.py).
TINY_TOKENIZER_PATH = pathlib.Path(__file__).parent / "assets" / "tiny_prompt_tokenizer.model"
# The same kind of model trained on Meta-World's 50 task sentences (sim/metaworld/prompt_tokenizer.py): its
# prompts in whole-word pieces, so the Meta-World base's prompt holds in fewer tokens.
METAWORLD_TOKENIZER_PATH = pathlib.Path(__file__).parent / "assets" / "metaworld_prompt_tokenizer.model"
DEFAULT_MAX_TOKEN_LEN = 200
STATE_BINS = 256


def clean_prompt(prompt: str) -> str:
    return prompt.strip().replace("_", " ").replace("\n", " ")


def discretize_state(state: np.ndarray) -> np.ndarray:
    """Normalised state [D] -> bin indices [D] int64 in [-1, 255] (256 bins on [-1, 1], no clipping)."""
    bins = np.linspace(-1.0, 1.0, STATE_BINS + 1)[:-1]
    return np.digitize(np.asarray(state), bins=bins) - 1


def format_state_prompt(prompt: str, state: np.ndarray) -> str:
    """pi0.5's text for the discrete-state format (before tokenisation)."""
    state_str = " ".join(str(int(v)) for v in discretize_state(state))
    return f"Task: {clean_prompt(prompt)}, State: {state_str};\nAction: "


def resolve_tokenizer_path(configured: str | os.PathLike | None) -> pathlib.Path:
    """Configured path, else $PRIORVLA_PALIGEMMA_TOKENIZER, else openpi's cache; error if none exists."""
    candidates: list[tuple[str, pathlib.Path]] = []
    if configured:
        candidates.append(("config field tokenizer_path", pathlib.Path(configured).expanduser()))
    elif os.environ.get(TOKENIZER_ENV_VAR):
        candidates.append((f"${TOKENIZER_ENV_VAR}", pathlib.Path(os.environ[TOKENIZER_ENV_VAR]).expanduser()))
    else:
        candidates.append(("openpi's cache", OPENPI_CACHE_PATH.expanduser()))
    for _, path in candidates:
        if path.is_file():
            return path
    where, path = candidates[0]
    raise TokenizerNotFoundError(
        f"SentencePiece tokenizer not found at {path} (from {where}). Put PaliGemma's tokenizer file "
        f"(paligemma_tokenizer.model, 4.3 MB, from gs://big_vision/paligemma_tokenizer.model or the "
        f"'tokenizer.model' of a PaliGemma checkpoint) there, or set {TOKENIZER_ENV_VAR} / the config's "
        f"tokenizer_path to its location. Tiny and simulation configs can use {TINY_TOKENIZER_PATH}."
    )


@functools.lru_cache(maxsize=8)
def _load_sentencepiece(path: str):
    import sentencepiece  # imported lazily: only tokenising needs it

    return sentencepiece.SentencePieceProcessor(model_file=path)


@dataclasses.dataclass(frozen=True)
class PromptTokenizer:
    """Tokenises prompts (and optionally the discretised state) to fixed-length ids and a mask.

    Attributes:
      model_path: SentencePiece model file (already resolved, see `resolve_tokenizer_path`).
      max_token_len: L, the padded length.
      discrete_state_input: use the "Task: ..., State: ...;\\nAction: " format.
    """

    model_path: str
    max_token_len: int = DEFAULT_MAX_TOKEN_LEN
    discrete_state_input: bool = True

    @classmethod
    def from_config(
        cls, tokenizer_path: str | None, max_token_len: int = DEFAULT_MAX_TOKEN_LEN, discrete_state_input: bool = True
    ) -> "PromptTokenizer":
        return cls(str(resolve_tokenizer_path(tokenizer_path)), max_token_len, discrete_state_input)

    @property
    def vocab_size(self) -> int:
        return int(_load_sentencepiece(self.model_path).get_piece_size())

    def token_ids(self, prompt: str, state: np.ndarray | None) -> list[int]:
        """Unpadded ids. `state`: normalised native-dimension state [D] (required with discrete state)."""
        sp = _load_sentencepiece(self.model_path)
        if self.discrete_state_input:
            if state is None:
                raise ValueError("discrete_state_input tokenisation needs the normalised state, got None")
            return [sp.bos_id(), *sp.encode(format_state_prompt(prompt, state))]
        return [sp.bos_id(), *sp.encode(clean_prompt(prompt)), *sp.encode("\n")]

    def tokenize(self, prompt: str, state: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Returns (tokens [L] int32, mask [L] bool); raises PromptTooLongError past max_token_len."""
        ids = self.token_ids(prompt, state)
        if len(ids) > self.max_token_len:
            raise PromptTooLongError(
                f"prompt tokenises to {len(ids)} tokens, more than max_token_len={self.max_token_len} "
                f"(prompt {prompt!r}); shorten the prompt or raise max_token_len"
            )
        tokens = np.zeros(self.max_token_len, dtype=np.int32)
        tokens[: len(ids)] = ids
        mask = np.zeros(self.max_token_len, dtype=bool)
        mask[: len(ids)] = True
        return tokens, mask

    def decode(self, tokens: np.ndarray, mask: np.ndarray | None = None) -> str:
        ids = [int(t) for t, m in zip(tokens, mask if mask is not None else np.ones(len(tokens), bool)) if m]
        sp = _load_sentencepiece(self.model_path)
        return sp.decode([i for i in ids if i != sp.bos_id()])
