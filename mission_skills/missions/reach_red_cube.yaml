# Reach: the red cube among other cubes, seen from above, the Imagine2Servo way (the paper's Algorithm 1 followed by a hard-coded grasp).
#
#   i2s-flight mission mission_skills/missions/reach_red_cube.yaml --seed 3   # simulated xArm6
#
# The same skill that flies the drone through a door (door_cross.yaml) servoes the arm's
# wrist camera to the pre-grasp pose, then the grasp skill closes the gripper and lifts.
# Exit 0 when the simulator's judge says "reached" right after imagine_servo: within 3 cm
# and 0.03 (quaternion-difference norm) of the expert pre-grasp camera pose, no collision.
#
# The whole file is validated before anything starts; an error names file:line, the field
# and the value, e.g.
#   reach_red_cube.yaml:84: steps[1].grasp.speed_m_s: must be > 0, got -1.0
# Unknown fields are errors. Units are in the names: _m metres, _m_s metres per second,
# _rad_s radians per second, _s seconds, _hz per second.

name: reach_red_cube              # used in the run folder name: runs/<timestamp>_reach_red_cube/
description: >-
  Reach the pre-grasp pose over the red cube among other cubes, seen from above: let the foresight imagine the views on the way
  and servo the wrist camera through them (6 DoF), then close the gripper and lift.

# The arm (robot: makes this an arm mission; a drone mission has vehicle:). "sim" starts
# the simulated agent (i2s-flight agent xarm --sim) in its own process and talks to it
# over loopback Zenoh; the command line's --connect tcp/HOST:PORT uses a running agent
# instead (a simulator is reset to this task and --seed; a real arm is driven as it is).
robot:
  kind: xarm
  connection: sim
  task: red_cube
  name: xarm                    # Zenoh keys i2s/xarm/...
  clock: lockstep               # the simulator waits for each wrist frame to be handled
  rate_hz: 10                   # agent ticks per second: one frame, one twist step each

# The subgoal generator: the shipped learned editor (models/reach, docs/foresight.md "The
# reach_warp editor"). From the wrist and overhead views and the prompt it predicts where
# the pre-grasp camera is and warps the wrist view to a step of at most step_m and
# step_rad toward it; when the prediction is within arrive_m and arrive_deg it hands out
# the view itself and the loop ends. It reads the images and the arm's own wrist-camera
# pose (its kinematics), nothing of the simulator's (the agent runs --no-privileged). The
# privileged simulator oracle stays available: i2s-flight mission reach_red_cube.yaml --foresight oracle.
foresight:
  backend: reach_warp
  options: {model_dir: models/reach, step_m: 0.1, step_rad: 0.2, arrive_m: 0.01, arrive_deg: 1.5}

# The core's twist governor (i2s_flight/safety.py, govern_twist): every twist to the arm
# passes it. Speeds are norms; the whole twist is scaled down, so its direction is kept.
# The agent has its own limits (0.15 m/s, 0.5 rad/s, a workspace box, a command timeout).
safety:
  max_speed_m_s: 0.15
  max_rate_rad_s: 0.5
  max_accel_m_s2: 1.0           # how fast the commanded twist may change
  max_ang_accel_rad_s2: 3.0

# The wrist camera (the agent renders width x height; 96 px keeps a step short), and the
# overhead camera, whose view goes to the multi-view foresight with every wrist frame.
camera:
  width: 96
  height: 96
  overhead: true

steps:
  # 1. Algorithm 1: imagine a subgoal from the current view and the prompt, servo until
  #    the photometric error is below eps_phi, imagine the next; stop when two successive
  #    subgoals differ by less than eps_p (the editor hands out the view itself once it
  #    says the pre-grasp pose is reached) or after subgoal_budget subgoals.
  - skill: imagine_servo
    prompt: "reach the red cube"
    eps_phi: 300                # sum((I - I*)^2) / (H * W), uint8 RGB, at 96 px; about
                                # 1 cm and 0.02 from the pre-grasp pose in these scenes
    eps_p: 50                   # successive-subgoal difference (same scale)
    subgoal_budget: 12
    servo_max_steps: 50         # control steps per subgoal before imagining the next
    controller: rtvs            # the paper's controller, solving in the camera's 6 DoF
    controller_options:
      depth: "true"             # the simulator's depth image (a wrist RGB-D camera on a
                                # real arm); "dfvs" estimates it from the flow instead
      adaptive_horizon_value: 3 # the prediction horizon near the goal (control steps)
      iterations: 10            # optimiser steps of the directional network per step
      hidden: [128, 64]         # its layer widths (small: a step stays ~10 ms)
    timeout_s: 120              # the whole step (sim time); on timeout the arm stops

  # 2. The hard-coded skill: close the gripper, then lift straight up (base z).
  - skill: grasp
    lift_m: 0.05
    speed_m_s: 0.03
