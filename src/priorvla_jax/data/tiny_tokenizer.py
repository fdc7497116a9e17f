"""Trains the small SentencePiece model committed as assets/tiny_prompt_tokenizer.model.

Tiny and simulation configs use it instead of PaliGemma's 257k-piece model (4.3 MB, not redistributable
here). It is trained on the project's own prompts (LIBERO, ALOHA, RoboTwin-style tasks), the words of the
pi0.5 prompt template and every state bin integer, with byte fallback so that any text still encodes, and
the same interface as the PaliGemma model (BOS id, "\\n" as a piece, no dummy prefix, digits split).

    python -m priorvla_jax.data.tiny_tokenizer            # rewrites the committed model
"""

from __future__ import annotations

import io
import pathlib

from priorvla_jax.data.tokenizer import STATE_BINS, TINY_TOKENIZER_PATH

VOCAB_SIZE = 512

# Prompts of the benchmarks this project trains on (LIBERO suites, ALOHA sim/real, RoboTwin-style tasks).
PROMPTS = (
    "put both the alphabet soup and the tomato sauce in the basket",
    "put both the cream cheese box and the butter in the basket",
    "turn on the stove and put the moka pot on it",
    "put the black bowl in the bottom drawer of the cabinet and close it",
    "put the white mug on the left plate and put the yellow and white mug on the right plate",
    "pick up the book and place it in the back compartment of the caddy",
    "put the white mug on the plate and put the chocolate pudding to the right of the plate",
    "put both the alphabet soup and the cream cheese box in the basket",
    "put both moka pots on the stove",
    "put the yellow and white mug in the microwave and close it",
    "open the middle drawer of the cabinet",
    "put the bowl on the stove",
    "put the wine bottle on top of the cabinet",
    "open the top drawer and put the bowl inside",
    "put the bowl on top of the cabinet",
    "push the plate to the front of the stove",
    "put the cream cheese in the bowl",
    "turn on the stove",
    "put the bowl on the plate",
    "put the wine bottle on the rack",
    "pick up the black bowl between the plate and the ramekin and place it on the plate",
    "pick up the alphabet soup and place it in the basket",
    "pick up the ketchup and place it in the basket",
    "pick up the milk and place it in the basket",
    "pick up the orange juice and place it in the basket",
    "transfer the cube", "insert the peg into the socket", "fold the towel", "open the lid",
    "stack the blocks", "place the object in the container", "hand over the block", "lift the pot",
    "put the marker in the cup", "do something", "pick up the cube", "open drawer", "close the door",
)
TEMPLATE_WORDS = ("Task: ", ", State: ", ";\nAction: ", "\n")


def training_sentences(prompts: tuple[str, ...] = PROMPTS) -> list[str]:
    bins = " ".join(str(i) for i in range(-1, STATE_BINS))
    return [
        *prompts,
        *(f"Task: {p}, State: {bins};\nAction: " for p in prompts),
        *TEMPLATE_WORDS,
    ]


def train(
    output: pathlib.Path = TINY_TOKENIZER_PATH, vocab_size: int = VOCAB_SIZE, prompts: tuple[str, ...] = PROMPTS
) -> pathlib.Path:
    """Trains a model on `prompts` (with the template and the state bins) and writes it to `output`."""
    import sentencepiece

    model = io.BytesIO()
    sentencepiece.SentencePieceTrainer.train(
        sentence_iterator=iter(training_sentences(prompts)),
        model_writer=model,
        vocab_size=vocab_size,
        model_type="bpe",
        character_coverage=1.0,
        byte_fallback=True,
        split_digits=True,
        # Like Gemma's tokenizer: text is not normalised, whitespace kept, no "▁" added at the start.
        normalization_rule_name="identity",
        add_dummy_prefix=False,
        remove_extra_whitespaces=False,
        allow_whitespace_only_pieces=True,
        user_defined_symbols=["\n"],
        pad_id=0, unk_id=1, bos_id=2, eos_id=3,
        hard_vocab_limit=False,
        num_threads=1,
        minloglevel=2,
    )
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_bytes(model.getvalue())
    return output


def main(output: pathlib.Path = TINY_TOKENIZER_PATH, vocab_size: int = VOCAB_SIZE) -> None:
    """Trains the tiny tokenizer.

    Args:
        output: where the SentencePiece model is written.
        vocab_size: its vocabulary size.
    """
    path = train(output, vocab_size)
    print(f"wrote {path} ({path.stat().st_size} bytes)")


if __name__ == "__main__":
    import tyro

    tyro.cli(main)
