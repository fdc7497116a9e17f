"""Trains the SentencePiece model committed as data/assets/metaworld_prompt_tokenizer.model.

The tiny tokenizer (data/tiny_tokenizer.py) never saw Meta-World's sentences and spells them in 6-29 pieces;
padded to the longest, the prompt was the largest token group of the Meta-World base's sequence. This model
is trained the same way (byte fallback, digits split, the pi0.5 template and every state bin) on the 50
tasks' sentences (tasks.prompt) with 768 pieces (512 leave the longer words in fragments: 45 tokens for the
longest prompt instead of 39), so each sentence spells in 4-13 mostly whole-word pieces.

    python -m priorvla_jax.sim.metaworld.prompt_tokenizer      # rewrites the committed model
"""

from __future__ import annotations

import pathlib

from priorvla_jax.data import tiny_tokenizer
from priorvla_jax.data.tokenizer import METAWORLD_TOKENIZER_PATH
from priorvla_jax.sim.metaworld import tasks

VOCAB_SIZE = 768


def prompts() -> tuple[str, ...]:
    """The sentences the model is trained on: the 50 tasks' prompts, as the policy sends them."""
    return tuple(tasks.prompt(t) for t in tasks.all_tasks())


def train(output: pathlib.Path = METAWORLD_TOKENIZER_PATH) -> pathlib.Path:
    return tiny_tokenizer.train(output, VOCAB_SIZE, prompts())


def main(output: pathlib.Path = METAWORLD_TOKENIZER_PATH) -> None:
    """Trains the Meta-World prompt tokenizer.

    Args:
        output: where the SentencePiece model is written.
    """
    path = train(output)
    print(f"wrote {path} ({path.stat().st_size} bytes)")


if __name__ == "__main__":
    import tyro

    tyro.cli(main)
