"""STATUSTEXT as the autopilot meant it: MAVLink 2 splits a text longer than 50 characters
into chunks with one ``id`` and a ``chunk_seq`` each, the last one shorter than 50 (PX4's
"Arming denied: Resolve system health failures first" is 51: its last chunk is "t"). A
reader that keeps each message's ``text`` reports "t" as the refusal's reason."""

from __future__ import annotations

from dataclasses import dataclass, field

TEXT_FIELD = 50  # characters in one STATUSTEXT's text


@dataclass
class TextChunks:
    """Joins chunked STATUSTEXTs; :meth:`add` returns each whole text once, when its last
    chunk arrives (``id`` 0: a text in one message). A text whose next chunk is lost is
    returned as far as it came when a text with another id starts."""

    _id: int = 0
    _parts: dict[int, str] = field(default_factory=dict)

    def add(self, text: str, text_id: int = 0, chunk_seq: int = 0) -> list[str]:
        out: list[str] = []
        if text_id == 0:
            out += self._flush()
            return [*out, text]
        if text_id != self._id:
            out += self._flush()
            self._id = text_id
        self._parts[int(chunk_seq)] = text
        if len(text) < TEXT_FIELD:  # the last chunk
            out += self._flush()
        return out

    def _flush(self) -> list[str]:
        if not self._parts:
            return []
        text = "".join(self._parts[k] for k in sorted(self._parts))
        self._parts = {}
        self._id = 0
        return [text]
