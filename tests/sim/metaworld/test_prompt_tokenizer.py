"""The Meta-World prompt tokenizer: reproduced by its script, every task's pi0.5 prompt fits the base."""

from __future__ import annotations

import numpy as np
import sentencepiece

from priorvla_jax.data.tokenizer import METAWORLD_TOKENIZER_PATH, TINY_TOKENIZER_PATH, PromptTokenizer
from priorvla_jax.models.model_configs import get_model_config
from priorvla_jax.sim.metaworld import prompt_tokenizer, tasks

# Normalised states whose bins have 1, 2 and 3 digits (-1, 0..9, 10..99, 100..255) in every dimension.
STATES = [np.full(4, v) for v in (-1.5, -0.999, -0.95, -0.5, 0.0, 0.5, 0.999)]


def test_model_is_reproduced_by_its_script(tmp_path):
    rebuilt = prompt_tokenizer.train(tmp_path / "mw.model")
    assert rebuilt.read_bytes() == METAWORLD_TOKENIZER_PATH.read_bytes()


def test_every_task_prompt_fits_the_base_and_round_trips():
    model = get_model_config("pi05_mw")
    sp = sentencepiece.SentencePieceProcessor(model_file=str(METAWORLD_TOKENIZER_PATH))
    assert sp.get_piece_size() <= model.vocab_size
    tok = PromptTokenizer(str(METAWORLD_TOKENIZER_PATH), model.max_token_len)
    tiny = PromptTokenizer(str(TINY_TOKENIZER_PATH), 200)
    for task in tasks.all_tasks():
        text = tasks.prompt(task)
        assert sp.decode(sp.encode(text)) == text
        for state in STATES:
            tokens, mask = tok.tokenize(text, state)  # raises PromptTooLongError past max_token_len
            assert tok.decode(tokens, mask).endswith("Action: ")
            # The reason for the model: fewer pieces than the tiny tokenizer's for every sentence.
            assert mask.sum() < len(tiny.token_ids(text, state))
    # No fragment of a sentence needs byte fallback.
    byte_pieces = {i for i in range(sp.get_piece_size()) if sp.is_byte(i)}
    assert not byte_pieces & {i for t in tasks.all_tasks() for i in sp.encode(tasks.prompt(t))}
