# bodylink default configuration: the loopback backend (fake robot, simulated operator).
# These values are also the built-in defaults (`bodylink run` without --config uses them).
# Units are in the key names. Every key is checked; an unknown key is an error.

loop:
  rate_hz: 200.0          # control loop rate [Hz]
  spin_s: 0.0005          # spin this long before each tick instead of sleeping [s]
  max_dt_s: 0.05          # longest step the integrators accept after a late tick [s]

control:
  mode: dual              # joystick | body | dual
  gain_per_s: 0.5         # resolved-rate gain k [1/s] (the paper's value)
  damping: 0.02           # damping of the pseudo-inverse
  joint_speed_limit_rad_s: 0.5
  cartesian_speed_limit_m_s: 0.15
  angular_speed_limit_rad_s: 0.5
  joint_limit_margin_rad: 0.1   # motion toward a joint limit stops this far from it [rad]

robot:
  model: gen3             # gen3 (Kinova Gen3 7-DOF) | jaco2 (Kinova Jaco 2 6-DOF)
  start_joint_positions_deg: null   # null: the model's own start pose (Gen3 "Home")
  adapter:
    kind: fake            # the loopback arm: integrates the commanded joint velocities
    lag_s: 0.03           # first-order lag of its joint velocity loop [s]
    latency_s: 0.01       # command transport delay [s]

inputs:
  body:
    kind: simulated       # the simulated operator's thorax marker
  joystick:
    kind: simulated       # the simulated operator's hand on a 3D joystick
  joystick_mapping:
    gain_m_s: 0.2         # speed of the desired point at full deflection [m/s]
    deadband: 0.08        # fraction of full scale read as zero
    axes_in_world: ["+x", "+y", "+z"]   # world axis of device x, y, z
  body_timeout_s: 0.1     # an older body sample is not used: the link holds [s]
  joystick_timeout_s: 0.1 # an older non-zero joystick value counts as zero [s]

simulated_operator:
  seed: 1
  thorax_offset_from_effector_m: [0.94, 0.25, 0.19]
  reaction_time_s: [0.25, 0.45]
  visual_delay_s: 0.1
  body_gain_per_s: 4.0
  body_angular_speed_limit_rad_s: 0.8
  body_step_speed_limit_m_s: 0.25
  body_step_range_m: 0.25
  joystick_full_deflection_error_m: 0.05
  sway_rad: 0.003
  sway_m: 0.002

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
