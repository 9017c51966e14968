"""The soak flight: repeated imagine-servo missions in the lockstep SITL with injected
faults (camera drop-outs, foresight delays, MAVLink cuts, loss, reordering, duplication),
then every invariant checked from the logs. ``python -m soak --minutes 10 --seed 0``;
docs/security.md ("Soak flight")."""
