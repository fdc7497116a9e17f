"""Prompt formats of docs/data.md ("Tokeniser"), tokenisation with BOS and padding, errors, and the tiny model."""

import numpy as np
import pytest
import sentencepiece

from priorvla_jax.data import tiny_tokenizer
from priorvla_jax.data.errors import PromptTooLongError, TokenizerNotFoundError
from priorvla_jax.data.tokenizer import (
    TINY_TOKENIZER_PATH,
    TOKENIZER_ENV_VAR,
    PromptTokenizer,
    discretize_state,
    format_state_prompt,
    resolve_tokenizer_path,
)

STATE = np.array([-1.5, -1.0, 0.0, 0.5, 0.9999, 1.0, 2.0, -0.99])


def test_discretisation_hand_computed():
    # bins are -1 + k/128; -1.5 is below the first edge -> -1 (no clipping); -0.99 lies in [-1, -1 + 1/128).
    assert discretize_state(STATE).tolist() == [-1, 0, 128, 192, 255, 255, 255, 1]


def test_state_prompt_string():
    text = format_state_prompt("  pick_up the\ncube  ", STATE)
    assert text == "Task: pick up the cube, State: -1 0 128 192 255 255 255 1;\nAction: "


def test_tokenize_both_formats_against_sentencepiece():
    sp = sentencepiece.SentencePieceProcessor(model_file=str(TINY_TOKENIZER_PATH))
    with_state = PromptTokenizer(str(TINY_TOKENIZER_PATH), max_token_len=64, discrete_state_input=True)
    tokens, mask = with_state.tokenize("pick_up the\ncube", STATE)
    want = [sp.bos_id()] + sp.encode("Task: pick up the cube, State: -1 0 128 192 255 255 255 1;\nAction: ")
    assert tokens.dtype == np.int32 and mask.dtype == bool and tokens.shape == mask.shape == (64,)
    assert tokens[: len(want)].tolist() == want and not tokens[len(want):].any()
    assert mask.tolist() == [True] * len(want) + [False] * (64 - len(want))
    assert with_state.decode(tokens, mask) == "Task: pick up the cube, State: -1 0 128 192 255 255 255 1;\nAction: "

    plain = PromptTokenizer(str(TINY_TOKENIZER_PATH), max_token_len=32, discrete_state_input=False)
    tokens, mask = plain.tokenize(" fold_the towel ")
    want = [sp.bos_id()] + sp.encode("fold the towel") + sp.encode("\n")
    assert tokens[: mask.sum()].tolist() == want and mask.sum() == len(want)


def test_over_long_prompt_is_an_error():
    tok = PromptTokenizer(str(TINY_TOKENIZER_PATH), max_token_len=20, discrete_state_input=True)
    with pytest.raises(PromptTooLongError, match=r"max_token_len=20"):
        tok.tokenize("pick up the cube", STATE)
    # Exactly max_token_len fits (no silent truncation of anything that fits).
    n = len(tok.token_ids("pick up the cube", STATE))
    tokens, mask = PromptTokenizer(str(TINY_TOKENIZER_PATH), n, True).tokenize("pick up the cube", STATE)
    assert mask.all()


def test_missing_tokenizer_names_where_it_looked(tmp_path, monkeypatch):
    missing = tmp_path / "nope" / "paligemma_tokenizer.model"
    with pytest.raises(TokenizerNotFoundError, match=str(missing)):
        resolve_tokenizer_path(str(missing))
    monkeypatch.setenv(TOKENIZER_ENV_VAR, str(missing))
    with pytest.raises(TokenizerNotFoundError, match=rf"{missing}.*\${TOKENIZER_ENV_VAR}"):
        resolve_tokenizer_path(None)
    monkeypatch.setenv(TOKENIZER_ENV_VAR, str(TINY_TOKENIZER_PATH))
    assert resolve_tokenizer_path(None) == TINY_TOKENIZER_PATH


def test_tiny_model_is_small_and_reproduced_by_its_script(tmp_path):
    assert TINY_TOKENIZER_PATH.stat().st_size < 64_000
    rebuilt = tiny_tokenizer.train(tmp_path / "tiny.model")
    assert rebuilt.read_bytes() == TINY_TOKENIZER_PATH.read_bytes()
    sp = sentencepiece.SentencePieceProcessor(model_file=str(TINY_TOKENIZER_PATH))
    # Byte fallback: text outside the training prompts still round-trips.
    assert sp.decode(sp.encode("Zürich 42 — ok")) == "Zürich 42 — ok"
