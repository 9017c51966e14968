# Door crossing, the Imagine2Servo way (the paper's Algorithm 1 followed by a hard-coded skill).
#
#   i2s-flight mission mission_skills/missions/door_cross.yaml     # embedded SITL (make fly)
#
# Copy this file to write your own mission. The whole file is validated before anything is
# sent to the vehicle; an error names file:line, the field and the value, e.g.
#   door_cross.yaml:120: steps[4].forward.speed_m_s: must be > 0, got -1.0
# Unknown fields are errors, so a typo never silently falls back to a default.
#
# Units are in the names: _m metres, _m_s metres per second, _deg degrees, _s seconds.
# Altitudes are above home (where the vehicle armed); "down" is positive downwards (NED).

name: door_cross                # used in the run folder name: runs/<timestamp>_door_cross/
description: >-
  Take off facing roughly towards a door (about 2 m tall, some of its frame in view), let
  the foresight model imagine the views that lead up to the door and servo through them,
  then fly straight through.

# How to reach the autopilot; the command line's --connect overrides it. "sitl" starts
# the embedded simulator. PX4 SITL: udpin://0.0.0.0:14540. A real drone over a radio or
# the flight controller's USB port: serial:///dev/ttyACM0:921600 (or the companion's UART).
vehicle:
  connection: sitl
  autopilot: mavlink            # mavlink (pymavlink) or mavsdk; both fly PX4 and ArduPilot
  connect_timeout_s: 30

# The subgoal generator: the shipped learned editor (models/door_cross, trained on a CPU;
# its model card says how and what it measured). It imagines the next view from the camera
# image alone (no pose, no simulator), so it flies a real drone the same way, and the
# embedded SITL then serves nothing privileged. A relative model_dir is looked up from the
# working directory, then from the source tree's root. Alternatives:
#   --foresight oracle          the PRIVILEGED simulator view along the expert path (SITL only)
#   backend: ip2p               the paper's InstructPix2Pix, e.g.
#     options: {model_dir: /path/to/door_cross_ip2p, steps: 100, image_guidance: 1.5, text_guidance: 7.5}
#   backend: remote             a model served on another machine
foresight:
  backend: warp
  options:
    model_dir: models/door_cross
    arrive_m: 0.2               # a predicted step shorter than this (and arrive_deg) means
    arrive_deg: 5.0             # "in front of the door": the subgoal is the view itself
    step_scale: 0.5             # each subgoal is half the predicted move: re-imagined twice as often
    arrive_wall_m: 1.2          # ... or when the wall it predicts is as near as the expert's last view

# The safety governor's limits (i2s_flight/safety.py). Every setpoint passes the governor;
# anything left out keeps its default. The mission is refused if a step asks for more
# than these allow (e.g. a forward speed above max_speed_xy_m_s).
safety:
  max_speed_xy_m_s: 0.5         # the RTVS speed cap of the authors' PyBullet code
  max_speed_up_m_s: 0.5
  max_speed_down_m_s: 0.5
  max_yaw_rate_rad_s: 0.8       # ~46 deg/s
  max_accel_m_s2: 1.5           # how fast the commanded velocity may change
  geofence_radius_m: 15.0       # horizontal circle around home
  min_alt_m: 0.3                # floor (only once in the air); takeoff and land pass
  max_alt_m: 3.0                # ceiling: well above the 2 m door, below an indoor roof
  fence_margin_m: 0.5           # outward motion stops this far inside a fence

# The onboard camera. zenoh_stream reads the SITL's camera (and a real drone's, if a
# publisher on the drone puts frames on Zenoh); opencv reads V4L2/GStreamer/RTSP.
# 256x256 is the image size the foresight model was trained on (the paper's setting).
camera:
  backend: zenoh_stream
  width: 256
  height: 256
  fps: 30
  mount:
    pitch_up_deg: 0.0           # level, looking forward
    offset_frd_m: [0.1, 0.0, 0.0]

steps:
  # 1. Arm and climb to about 1.2 m, roughly mid-height of a 2 m door, so that the door
  #    frame fills the view. Must lie inside the governor's altitude band
  #    [min_alt_m + fence_margin_m, max_alt_m - fence_margin_m] = [0.8, 2.5] m.
  - skill: takeoff
    alt_m: 1.2

  # 2. Let the vehicle settle (and the image stop wobbling) before servoing.
  - skill: hold
    duration_s: 2.0

  # 3. Algorithm 1: imagine a subgoal image from the current view and the prompt, servo
  #    until the photometric error is below eps_phi, imagine the next one; stop when two
  #    successive subgoals differ by less than eps_p (the foresight "has arrived": the
  #    doorway is right ahead) or after subgoal_budget subgoals.
  - skill: imagine_servo
    prompt: "cross the door"    # the prompt the foresight model was fine-tuned with
    eps_phi: 650                # photometric error sum((I - I*)^2) / (H * W), uint8 RGB;
                                # 650 as in the authors' PyBullet code (RTVS used 500)
    eps_p: 200                  # MSE between successive subgoals (authors' code: 200)
    subgoal_budget: 28          # at most this many (half steps: a door 5 m ahead, 1.5 m aside, ~26)
    servo_max_steps: 150        # control steps per subgoal before imagining the next one
                                # (5 s at 30 Hz: a warped subgoal is seldom matched within
                                # eps_phi, and imagining again from nearer corrects sooner)
    controller: rtvs            # the paper's IBVS controller; also ibvs, lm, photometric, cam-axis
    controller_options:         # RTVS on a multirotor (docs/method.md; docs/results.md, issue 15)
      depth: motion             # metric depth from the flow and the autopilot's own motion estimate
      depth_baseline_steps: 8   # ... between the frame 8 steps back and now (more parallax)
      iterations: 10            # Adam steps of the directional network per control step
      vehicle_tau_s: 0.65       # the vehicle's velocity lag, in the horizon's model: brake early
      selection: mean           # the network at its input's mean, not the best of fresh draws
    arrival: foresight          # eps_p ends the loop only where the editor says it has
                                # arrived (two alike half-step subgoals 2 m from the wall
                                # meant a servo that did not move, not arrival)
    timeout_s: 320              # the whole step; on timeout the mission holds, then lands

  # 4. The last steps: in front of the door the servo stops 0.3-0.6 m beside its axis at
  #    times (a warped view of the door wall moves alike for a slide and a turn). Look,
  #    take the step the foresight says is left (its predicted camera move) by the
  #    autopilot's velocity, look again; done when that step is below 0.08 m sideways and
  #    3 deg. Foresights that paint pixels (ip2p, final-image) give no move: skipped.
  - skill: align
    prompt: "cross the door"
    max_moves: 3

  # 5. The hard-coded skill: fly straight through the door. 2 m clears the frame and the
  #    drone's own length; 0.5 m/s is slow enough to stop if something goes wrong.
  - skill: forward
    distance_m: 2.0
    speed_m_s: 0.5

  # 6. Land on the other side and wait until the autopilot reports landed.
  - skill: land
