# bodylink default configuration: the loopback backend (fake robot, simulated operator).
# These values are also the built-in defaults (`bodylink run` without --config uses them).
# Units are in the key names. Every key is checked; an unknown key is an error.

loop:
  rate_hz: 200.0          # control loop rate [Hz]
  spin_s: 0.0001          # wake on a timerfd this long before each tick, spin the rest [s]
  max_dt_s: 0.05          # longest step the integrators accept after a late tick [s]

control:
  mode: dual              # joystick | body | dual (the paper's modes) | mixed | bubble (below)
  mixing:                 # mixed mode: where each axis of the body frame at t0 (X forward, Y left, Z up) moves from
    axes_from: [joystick, body, body]   # depth on the joystick; lateral and vertical from the body
  bubble:                 # bubble mode: the body alone
    zone_deg: 10.0        # inside this turn of the body since t0 the link is rigid (body mode) [deg]
    zone_m: 0.03          # ... and inside this displacement of the body since t0 [m]
    rate_per_s: 2.0       # past it, the tip moves at this rate per metre it leads the zone's border [1/s]
  attach:                 # attach and detach per task
    start_attached: true  # attached from the arm on (the paper's); false: the arm holds still until attached
    detach_on_target: false   # a reached target detaches the link: one attach per task
    pointer: none         # the attach gesture: none | head (the head's forward axis) | gaze (inputs.gaze)
    dwell_s: 1.0          # the pointer rests on the effector this long to attach [s]
    cone_deg: 6.0         # "on the effector": within this angle of the ray, seen from its origin [deg]
    radius_m: 0.05        # ... or within this distance of the ray [m]
    pointer_max_age_s: 0.2    # an older gaze ray is not used [s]
  orientation:            # what turns the effector's desired orientation
    source: held          # held (the orientation at t0, the paper's) | joystick (SpaceMouse rotations) | body
    joystick_gain_rad_s: 0.6   # joystick: angular speed at full twist [rad/s]
    body_gain: 1.0        # body: fraction of the body's rotation since t0 applied (1: turns as the body) [1]
    lead_limit_deg: 30.0  # the desired orientation leads the effector's by at most this [deg]
  gain_per_s: 0.5         # resolved-rate gain k [1/s] (the paper's value)
  damping: 0.02           # damping of the pseudo-inverse
  joint_speed_limit_rad_s: 0.5
  cartesian_speed_limit_m_s: 0.15
  angular_speed_limit_rad_s: 0.5
  joint_limit_margin_rad: 0.1   # motion toward a joint limit stops this far from it [rad]
  solver: dls             # dls: damped pseudo-inverse | qp: constrained QP (joint limits, keep-out boxes)
  qp:                     # the QP servo (solver: qp)
    posture_weight: 0.001         # pull toward the model's start posture (the Gen3's redundancy)
    arm_points: null              # null: the model's effector, wrist and elbow, each with a radius
    activation_distance_m: 0.1    # a point this close to a (radius-grown) keep-out box is constrained [m]
    gamma: 0.02                   # share of the distance to a box face a point may close per tick
    body_boxes: []                # keep-out boxes in the body frame E_H, moving with it: [{min_m, max_m}] [m]
    max_iterations: 100           # solver iteration cap per tick
    time_limit_s: 0.005           # a solve that takes longer (checked after it) is a failure and a stop [s]
  amplification:          # the body's motion since t0 scaled before the link sees it (1, 1: the paper's modes)
    rotation_gain: 1.0          # the body's rotation since t0 times this swings the link
    translation_gain: 1.0       # ... and its translation since t0 times this moves it
    pivot_in_body_m: [0.0, 0.0, 0.0]   # the point the body turns about, in E_H (the link swings about it) [m]
  range_fit: null         # a participant's range file (bodylink range-calibrate): sets amplification and the bubble

robot:
  model: gen3             # gen3 (Kinova Gen3 7-DOF) | jaco2 (Kinova Jaco 2 6-DOF)
  start_joint_positions_deg: null   # null: the model's own start pose (Gen3 "Home")
  adapter:
    kind: fake            # the loopback arm: integrates the commanded joint velocities
    lag_s: 0.03           # first-order lag of its joint velocity loop [s]
    latency_s: 0.01       # command transport delay [s]
  base_pose_in_world:     # the robot base's pose in the world frame W (every pose is in W)
    position_m: [0.0, 0.0, 0.0]
    quat_xyzw: [0.0, 0.0, 0.0, 1.0]   # identity: W is the robot base

inputs:
  body:
    kind: simulated       # the simulated operator's thorax marker
  joystick:
    kind: simulated       # the simulated operator's hand on a 3D joystick
  joystick_mapping:
    gain_m_s: 0.2         # speed of the desired point at full deflection [m/s]
    deadband: 0.08        # fraction of full scale read as zero
    axes_in_world: ["+x", "+y", "+z"]   # world axis of device x, y, z
  gaze:
    kind: none            # none | hololens (the headset's eye gaze on <prefix>/headset/gaze)
  body_age_limits:        # age of the newest body sample, from receipt on the daemon clock [s]
    decelerate_s: 0.05    #   older: a controlled stop starts (latched: re-arm to go on)
    zero_s: 0.1           #   older: the command is exactly zero
    lost_s: 1.0           #   older: the source is lost (re-acquired after safety.reacquire_frames)
  joystick_age_limits:    # the same for a non-zero joystick value (at rest it may be silent) [s]
    decelerate_s: 0.05
    zero_s: 0.1
    lost_s: 1.0

simulated_operator:
  seed: 1
  thorax_offset_from_effector_m: [0.94, 0.25, 0.19]
  reaction_time_s: [0.25, 0.45]
  visual_delay_s: 0.1
  body_gain_per_s: 4.0
  body_angular_speed_limit_rad_s: 0.8
  body_step_speed_limit_m_s: 0.25
  body_step_range_m: 0.25
  posture_limits_rad: [0.8, 0.5, 0.4]   # how far the trunk twists, leans forward/back, sideways [rad]
  joystick_full_deflection_error_m: 0.05
  sway_rad: 0.003
  sway_m: 0.002
  arm_after_s: 0.3        # the participant asks to arm after this long (null: never) [s]
  dual_body_share: 1.0    # dual mode: the share of a reach done with the body first (a campaign varies it)
  learning_per_trial: 0.0 # per repeated trial of a mode: faster, and more body (a campaign varies it)

task:
  enabled: true
  sphere_radius_m: 0.15   # targets on a 15 cm sphere around the start position
  sphere_targets: 15      # 15 sphere points + 15 returns to the center = 30 targets
  tolerance_m: 0.02       # reached when the effector stays within 2 cm ...
  dwell_s: 1.0            # ... for 1 s

zenoh:
  enabled: true
  prefix: bodylink
  mode: peer
  listen: ["tcp/127.0.0.1:7447"]
  connect: []
  multicast_scouting: false
  state_rate_hz: null     # null: publish bodylink/state every tick
  display_rate_hz: 30.0   # bodylink/state/display, the viewers' copy of the state [Hz]; null: none
  security:               # off: loopback only. To open the daemon to the headset's network, see
    user: null            # config.lab.yaml and the README ("Who may command the robot").
    password_file: null
    dictionary_file: null
    access_control:
      enabled: false
      may_command: []
      may_stop: []
      may_publish_pose: []
      may_publish_inputs: []
      may_observe: null
    tls: null
    allow_unauthenticated_network: false

safety:                   # the safety layer (README: "Safety"); every value is checked at start
  joint_acceleration_limit_rad_s2: 1.0  # largest change of a joint speed command while armed
  stop_deceleration_rad_s2: 2.0         # deceleration of a controlled stop
  cartesian_speed_hard_cap_m_s: 0.25    # control.cartesian_speed_limit_m_s may never exceed it
  singularity_scale_from: 17.0          # Jacobian condition number where speed scaling starts
  singularity_halt_at: 30.0             # ... and where motion toward the singularity halts
  singularity_leaving_multiplier: 2.0   # both are this much wider when moving away
  workspace_box_in_world:               # effector and desired point stay inside [m]
    min_m: [-0.9, -0.9, 0.05]
    max_m: [0.9, 0.9, 1.2]
  keep_out_boxes_in_world: []           # boxes never entered, e.g. around the user [m]
  robot_feedback_timeout_s: 0.05        # older joint feedback: stop, fault
  watchdog_timeout_s: 0.1               # no loop tick for this long: a thread stops the arm
  stop_call_timeout_s: 0.5              # longest wait for a best-effort robot stop
  quat_norm_tolerance: 0.01             # reject a quaternion with |norm - 1| above this
  # Jump rule: a body frame received dt after the previous one may lie min(jump_position_m +
  # max_body_speed_m_s * dt, jump_position_cap_m) from the last good one and turn min(jump_angle_deg +
  # max_body_turn_rate_deg_s * dt, jump_angle_cap_deg); dt on the daemon clock, never the frame counter.
  jump_position_m: 0.05                 # frames received together may differ this much [m]
  jump_angle_deg: 30.0                  # ... and turn this much [deg]
  max_body_speed_m_s: 2.0               # the allowance grows at a trunk's or head's top speed ...
  max_body_turn_rate_deg_s: 360.0       # ... and turn rate
  jump_position_cap_m: 0.15             # never further than this, however long the gap [m]
  jump_angle_cap_deg: 60.0              # ... nor turned further [deg]
  reacquire_frames: 10                  # consistent frames before a lost body source is used
  joystick_limit: 1.5                   # a deflection beyond this is dropped [full scale]
  buttons:                              # joystick buttons (0 first) acting as commands; null: none
    arm: null
    disarm: null
    stop: null
    reattach: null
    attach: null                        # attach the link (control.attach)
    detach: null                        # detach it: the arm holds still

record:
  path: null              # MCAP file of every input, state and event (bodylink replay); "{start}": the start time
  flush_interval_s: 0.5   # a crash loses at most this much of the end of the recording [s]

session:                  # `bodylink session`: the paper's protocol for one participant
  schedule: [joystick, body, dual, joystick, body, dual, joystick]   # Joystick 1, Body 1, ... Joystick 3
  gains_m_s: [0.1, 0.15, 0.2, 0.3, 0.4]   # joystick gains offered in the familiarisation [m/s]
  default_gain_index: 2   # the familiarisation starts with gains_m_s[2]
  familiarisation: true   # false: none, the default gain serves the session
  buttons:                # joystick buttons (0 first) for the session commands; null: none
    gain: null            #   familiarisation: the next gain
    keep: null            #   familiarisation: keep this gain
    next: null            #   rest: start the next trial
  sphere_center: first_trial_arm   # targets around the effector at the first trial's arm (one sphere
                                   # for the session) | each_trial_arm
  simulated_rest_s: 5.0            # loopback: the simulated experimenter's rest between trials [s]
  simulated_familiarisation_s: 20.0   # loopback: the simulated participant practises this long [s]
  simulated_gain_index: null       # loopback: the gain it keeps (null: a seeded choice)
  target_time_limit_s: null        # a target not validated this long is missed [s]; null: no limit

# The calibration files behind the {calibration: FILE} registrations above (none here), by key: the
# loader writes them from the files, so that every recording keeps the evidence of its registrations.
calibrations: {}
