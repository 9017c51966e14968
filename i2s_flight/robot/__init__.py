"""The app's side of robots other than the drone: the arm agent's link and camera feed.

- :mod:`i2s_flight.robot.arm_link`: the core's end of the arm's Zenoh contract
  (docs/manipulation.md): state and judge in, twists, gripper and lockstep acks out, the
  simulator's reset and world queries.
- :mod:`i2s_flight.robot.frame_feed`: the arm's wrist camera as a feed of frames.

The arm's runtime (governed twist stream, watchdogs) is the app's:
:mod:`i2s_flight.app.arm_runtime`.
"""
