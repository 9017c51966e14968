"""The app's side of robots other than the drone: the arm agent's link and runtime.

- :mod:`i2s_flight.robot.arm_link`: the core's end of the arm's Zenoh contract
  (docs/manipulation.md): state and judge in, twists, gripper and lockstep acks out, the
  simulator's reset and world queries.
- :mod:`i2s_flight.robot.arm_runtime`: :class:`ArmRuntime`, the arm's implementation of the
  skills' :class:`~mission_skills.skill.RobotRuntime` (governed twist stream, watchdogs).
"""
