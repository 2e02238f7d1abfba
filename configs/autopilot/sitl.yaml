# SITL on this machine: GCS over loopback UDP, position from the simulator over MAVLink,
# rudder through the simulated DroneCAN servo on an interface-local IPv6 multicast group.
#   autopilot --config configs/autopilot/sitl.yaml
#   sim-bridge servo --can-interface udp_multicast --can-channel ff01::6472:6f6e:6563:616e \
#       --can-port 43200 --vessel configs/vessels/kvlcc2.yaml
mavlink:
  sysid: 1
  links:
    - udpout:127.0.0.1:14550      # QGroundControl / MAVProxy / MAVSDK listen here
    - udpin:127.0.0.1:14551       # a second GCS or script may connect here
  tlog: true
nav:
  source: mavlink
  url: udpin:127.0.0.1:14660      # the simulator sends GLOBAL_POSITION_INT + ATTITUDE here
  clock: sim                      # control time = simulator time (time_boot_ms)
  stale_after_s: 1.0
can:
  interface: udp_multicast
  channel: "ff01::6472:6f6e:6563:616e"
  port: 43200
  hop_limit: 0
can_servo:
  node_id: 10
  servo_node_id: 20
controller:
  preset: default
modes:
  initial_mode: 4                 # HOLD
state_dir: out/sitl/state
logs_dir: out/sitl/logs
# Failsafes (docs/reliability.md; each a parameter, FS_*). The defaults, for reference:
# failsafe:
#   nav_action: hold            # FS_EKF_ACTION: no position in AUTO/GUIDED/RTL -> HOLD (report, disabled)
#   nav_rudder: amidships       # FS_NAV_RUDDER: or hold (keep the rudder where it stands)
#   nav_resume: when_asked      # FS_NAV_RESUME: or automatic (back to the mode left)
#   nav_resume_delay_s: 3.0     # FS_NAV_RES_S
#   gcs_enable: disabled        # FS_GCS_ENABLE: GCS loss continues; enabled / continue_auto -> FS_ACTION
#   gcs_timeout_s: 5.0          # FS_GCS_TIMEOUT
#   action: hold                # FS_ACTION: hold, rtl or none
#   timeout_s: 1.5              # FS_TIMEOUT: a servo fault this long [s, wall] -> HOLD
# MAVLink 2 signing (docs/mavlink.md "Signing"); the same passphrase in the ground station:
# mavlink:
#   signing: {key_file: out/sitl/signing.key, required: true}
