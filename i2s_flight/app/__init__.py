"""The app: the composition root, the top floor (docs/architecture.md).

It builds robots, cameras, foresight and controllers from a mission and flies it; nothing
below it imports it (import-linter contracts in pyproject.toml, run by ``make lint``).

- :mod:`.cli`: ``i2s-flight`` (typer), every command's entry.
- :mod:`.fly` (drone) and :mod:`.fly_arm` (arm): validate, connect, fly, report;
  :mod:`.flier`: what both share (options, exit codes, the live display).
- :mod:`.wiring`: mission -> cameras, foresight, signing keys.
- :mod:`.runtime` (drone) and :mod:`.arm_runtime` (arm): the governed command stream,
  watchdogs and fault scope (:mod:`.fault_scope`), acknowledgement pacing
  (:mod:`.ack_pacer`).
- :mod:`.runner`: runs a mission's steps with the skills of ``mission_skills``.
- :mod:`.embedded`, :mod:`.embedded_sitl`, :mod:`.embedded_agent`: the simulators as
  child processes, for a mission without ``--connect``.
- :mod:`.flightlog`: the run folder and its flight.jsonl.
"""
