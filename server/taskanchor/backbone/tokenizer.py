"""The prompt tokenizer: words of a fixed vocabulary, single digits, and a byte fallback.

The prompt is read as text. `<coords>0.40</coords>` is not special-cased beyond its tags being
vocabulary entries: the digits reach the fusion transformer as ordinary tokens, one per digit,
the way a real VLA's tokenizer hands them to its language model. Words outside the vocabulary
are spelled out byte by byte, so any instruction can be tokenized.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence

import torch

PAD, UNK_BYTE_OFFSET = 0, 1  # ids 1..256 are raw bytes
TAGS = ("<coords>", "</coords>", "<task>", "</task>")
_PIECES = re.compile(r"</?coords>|</?task>|[A-Za-z]+|\S")


def vocabulary_of(texts: Iterable[str]) -> tuple[str, ...]:
    """Every word of the given instructions, in first-seen order."""
    words = (piece for text in texts for piece in _PIECES.findall(text) if piece.isalpha())
    return tuple(dict.fromkeys(words))


class Tokenizer:
    def __init__(self, words: Iterable[str] = ()) -> None:
        self.words: tuple[str, ...] = tuple(
            dict.fromkeys((*TAGS, *(str(d) for d in range(10)), *words))
        )
        self._ids = {w: 257 + i for i, w in enumerate(self.words)}

    @property
    def vocab_size(self) -> int:
        return 257 + len(self.words)

    def tokenize(self, text: str) -> list[int]:
        ids: list[int] = []
        for piece in _PIECES.findall(text):
            token = self._ids.get(piece)
            if token is None:
                ids.extend(b + UNK_BYTE_OFFSET for b in piece.encode("utf-8"))
            else:
                ids.append(token)
        return ids

    def encode(
        self, texts: Sequence[str], max_len: int, device=None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """-> ids (B, L) int64 padded with PAD, mask (B, L) True on real tokens; L = longest."""
        encoded = [self.tokenize(text) for text in texts]
        too_long = [len(e) for e in encoded if len(e) > max_len]
        if too_long:
            raise ValueError(f"prompt of {max(too_long)} tokens exceeds the model's {max_len}")
        length = max((len(e) for e in encoded), default=0)
        ids = torch.full((len(encoded), length), PAD, dtype=torch.long)
        for i, e in enumerate(encoded):
            ids[i, : len(e)] = torch.tensor(e, dtype=torch.long)
        return ids.to(device), (ids != PAD).to(device)
