"""Hypothesis strategies for MAVLink messages of any type, from pymavlink's own tables.

Every field gets values of its wire type, with the special ones weighted in: NaN,
infinities, float32 extremes and denormals, 0 and the integer limits. Hints replace a
field's strategy by name (``target_system`` mostly 0 or 1, so that messages reach the
handlers).
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

from hypothesis import strategies as st

NAN, INF = float("nan"), float("inf")
_F32_SPECIAL = [
    NAN,
    INF,
    -INF,
    0.0,
    -0.0,
    3.4028235e38,
    -3.4028235e38,
    1e-45,
    1e5,
    1e5 + 1,
    -1e5 - 1,
]
_INT_BITS = {"int8_t": 8, "int16_t": 16, "int32_t": 32, "int64_t": 64}

FLOAT32 = st.one_of(
    st.sampled_from(_F32_SPECIAL), st.floats(width=32), st.floats(-10, 10, width=32)
)


def _scalar(kind: str) -> st.SearchStrategy[Any]:
    if kind == "float":
        return FLOAT32
    if kind == "double":
        return st.one_of(st.sampled_from([NAN, INF, -INF, 1e308]), st.floats())
    if kind in _INT_BITS:
        n = _INT_BITS[kind]
        lo, hi = -(2 ** (n - 1)), 2 ** (n - 1) - 1
        return st.one_of(st.sampled_from([lo, -1, 0, 1, hi]), st.integers(lo, hi))
    if kind.startswith("uint"):
        n = int(kind[4:-2])
        return st.one_of(st.sampled_from([0, 1, 2**n - 1]), st.integers(0, 2**n - 1))
    raise ValueError(f"no strategy for MAVLink field type {kind!r}")


def _field(kind: str, length: int) -> st.SearchStrategy[Any]:
    if kind == "char":
        text = st.one_of(
            st.binary(max_size=max(length, 1)),
            st.sampled_from([b"MIS_TAKEOFF_ALT", b"", b"\xff" * 16]),
        )
        return text.map(lambda b: b[: max(length, 1)])
    if length:
        return st.lists(_scalar(kind), min_size=length, max_size=length)
    return _scalar(kind)


def _hinted(hint: st.SearchStrategy[Any], kind: str) -> st.SearchStrategy[Any]:
    """A hint shared by fields of several widths (type_mask: u16 here, u8 there) wraps."""
    if kind.startswith("uint"):
        return hint.map(lambda v, m=2 ** int(kind[4:-2]): v % m)
    return hint


def message(
    dialect: ModuleType, name: str, hints: dict[str, st.SearchStrategy[Any]] | None = None
) -> st.SearchStrategy[Any]:
    """Messages of type ``name`` (e.g. ``"COMMAND_LONG"``) with any field values."""
    cls: Any = getattr(dialect, f"MAVLink_{name.lower()}_message")
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    hints = hints or {}
    fields = [
        _hinted(hints[f], types[f]) if f in hints else _field(types[f], lengths.get(f, 0))
        for f in cls.fieldnames
    ]
    return st.tuples(*fields).map(lambda values: cls(*values))
