"""Coverage-guided fuzzing of i2s-flight's input parsers (atheris/libFuzzer).

One module per target, each with ``check(data: bytes) -> None``: the property that any
input must satisfy. ``check`` returns when the input was decoded into a valid object or
refused with the module's documented error, and raises :class:`PropertyViolation` (or
lets any other exception through) when it was not: that is a crash to the fuzzer.

The same ``check`` functions back the hypothesis tests (``tests/fuzz/test_fuzz_*.py``)
and the corpus replay (``tests/fuzz/test_corpus.py``)::

    python -m fuzz --list
    python -m fuzz --target mission --seconds 30
    python -m fuzz --all --seconds 30          # a table: target, executions, exec/s, crashes
"""
