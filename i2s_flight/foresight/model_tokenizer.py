"""The project's own CLIP byte-level BPE tokenizer, written by code (no download): a
small vocabulary of the prompts' words and bytes."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

from i2s_flight.foresight.model_config import TOKENIZER_WORDS

# ---------------------------------------------------------------------------- tokenizer


def _bytes_to_unicode() -> dict[int, str]:
    """GPT-2 / CLIP's reversible map from bytes to printable characters."""
    bs = [
        *range(ord("!"), ord("~") + 1),
        *range(ord("¡"), ord("¬") + 1),
        *range(ord("®"), ord("ÿ") + 1),
    ]
    cs = list(bs)
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return {b: chr(c) for b, c in zip(bs, cs, strict=True)}


def tokenizer_files(
    words: tuple[str, ...] = TOKENIZER_WORDS,
) -> tuple[dict[str, int], list[tuple[str, str]]]:
    """A byte-level CLIP vocabulary and its merges: ids 0-255 are the bytes inside a word,
    256-511 the bytes ending a word (``</w>``), then one merge per step of spelling each of
    ``words`` left to right (so each becomes one token), then ``<|startoftext|>`` and
    ``<|endoftext|>``."""
    chars = [_bytes_to_unicode()[b] for b in range(256)]
    vocab = {c: i for i, c in enumerate(chars)}
    vocab.update({c + "</w>": 256 + i for i, c in enumerate(chars)})
    merges: list[tuple[str, str]] = []
    for word in words:
        symbols = [chars[b] for b in word.lower().encode("utf-8")]
        symbols[-1] += "</w>"
        left = symbols[0]
        for right in symbols[1:]:
            pair = (left, right)
            if left + right not in vocab:
                merges.append(pair)
                vocab[left + right] = len(vocab)
            left = left + right
    vocab["<|startoftext|>"] = len(vocab)
    vocab["<|endoftext|>"] = len(vocab)
    return vocab, merges


def write_tokenizer(directory: str | Path, max_prompt_tokens: int = 77) -> Path:
    """Write ``vocab.json``, ``merges.txt`` and ``tokenizer_config.json`` for a CLIP tokenizer
    into ``directory`` (created if needed); returns it."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    vocab, merges = tokenizer_files()
    (d / "vocab.json").write_text(json.dumps(vocab, ensure_ascii=False), encoding="utf-8")
    lines = ["#version: 0.2", *(f"{a} {b}" for a, b in merges)]
    (d / "merges.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")
    config = {"tokenizer_class": "CLIPTokenizer", "model_max_length": max_prompt_tokens}
    (d / "tokenizer_config.json").write_text(json.dumps(config), encoding="utf-8")
    return d


def build_tokenizer(max_prompt_tokens: int = 77) -> Any:
    """Our byte-level ``CLIPTokenizer``: files written by :func:`write_tokenizer`, loaded with
    ``CLIPTokenizer.from_pretrained(dir, local_files_only=True)``. No download."""
    from transformers import CLIPTokenizer

    with tempfile.TemporaryDirectory(prefix="i2s-tokenizer-") as tmp:
        return CLIPTokenizer.from_pretrained(
            str(write_tokenizer(tmp, max_prompt_tokens)), local_files_only=True
        )
