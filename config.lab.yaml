# bodylink lab configuration: the paper's set-up.
#   OptiTrack Motive (NatNet) tracks the thorax marker, a SpaceMouse gives the joystick velocity,
#   a Kinova Gen3 is servoed over Kortex, a HoloLens 2 app renders bodylink/state.
# Adjust the addresses to your network. Anything not given here keeps the value of config.yaml.
# The README's "Lab set-up" section explains each step.

control:
  mode: dual

robot:
  model: gen3
  adapter:
    kind: kortex                      # needs Kinova's kortex_api wheel (see README)
    ip_address: 192.168.1.10          # the arm's default address
    username: admin
    password: admin                   # change it on the arm, then here
    connection_inactivity_timeout_ms: 500
    command_rate_hz: 40.0             # Kortex processes high-level commands every 25 ms

inputs:
  body:
    kind: natnet                      # OptiTrack Motive streaming
    server_address: 192.168.1.20      # the Motive PC
    local_address: 192.168.1.30       # this PC's address on the Motive network
    use_multicast: false              # true if Motive's transmission type is Multicast
    rigid_body_name: thorax           # the rigid body on the participant's sternum
    motive_in_world:                  # from frame registration; identity: Motive's (Z-up) frame is W
      position_m: [0.0, 0.0, 0.0]
      quat_xyzw: [0.0, 0.0, 0.0, 1.0]
  joystick:
    kind: spacemouse                  # needs pyspacemouse and libhidapi-hidraw0 (see README)
  joystick_mapping:
    gain_m_s: 0.2                     # each participant chooses it in the familiarisation session
    deadband: 0.08
    axes_in_world: ["+x", "+y", "+z"]

task:
  enabled: true

zenoh:
  prefix: bodylink
  mode: peer
  # Loopback only by default. To let the headset (or its bridge) reach the daemon, listen on the
  # lab network's interface as well, e.g. "tcp/192.168.1.30:7447", and protect it (issue 4:
  # Zenoh authentication and access control).
  listen: ["tcp/127.0.0.1:7447"]
  connect: []
