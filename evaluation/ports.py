"""Agent port ranges per worker slot (pure).

Each reach episode's ``i2s-flight mission`` starts its own simulated arm agent, which
binds the first free TCP port of ``$I2S_AGENT_PORTS``. Episodes side by side each get a
range of their own, so two agents starting at the same moment never pick the same port.
"""

from __future__ import annotations

#: The agents' ports when neither --agent-ports nor $I2S_AGENT_PORTS says otherwise.
DEFAULT_AGENT_PORTS = "17400-17599"
#: Ports per worker at least: an agent that is still closing holds one for a moment.
MIN_PORTS_PER_WORKER = 4


def parse_port_range(text: str, what: str = "--agent-ports") -> tuple[int, int]:
    """``"FIRST-LAST"`` (inclusive) -> (FIRST, LAST)."""
    first, sep, last = text.strip().partition("-")
    try:
        lo, hi = int(first), int(last if sep else first)
    except ValueError:
        raise ValueError(f"{what}: expected FIRST-LAST, e.g. 17400-17599; got {text!r}") from None
    if not 0 < lo <= hi < 65536:
        raise ValueError(f"{what}: expected 0 < FIRST <= LAST < 65536; got {text!r}")
    return lo, hi


def worker_port_ranges(text: str, workers: int, what: str = "--agent-ports") -> list[str]:
    """Split the inclusive range ``text`` into ``workers`` disjoint ``"A-B"`` ranges."""
    lo, hi = parse_port_range(text, what)
    if workers < 1:
        raise ValueError(f"--jobs must be >= 1, got {workers}")
    each = (hi - lo + 1) // workers
    if each < MIN_PORTS_PER_WORKER:
        raise ValueError(
            f"{what}: {text!r} has {hi - lo + 1} ports, too few for {workers} job(s) "
            f"(need {MIN_PORTS_PER_WORKER} each); give a wider range or fewer --jobs"
        )
    return [f"{lo + i * each}-{lo + (i + 1) * each - 1}" for i in range(workers)]
