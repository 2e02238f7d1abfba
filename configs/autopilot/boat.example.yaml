# A boat: companion computer (Raspberry Pi class) with a telemetry radio, a GCS over
# Wi-Fi/Ethernet, position from a MAVLink navigation source on a serial port, and the
# rudder servo on can0. Copy, adapt, and run:  autopilot --config /etc/autopilot/boat.yaml
# (NMEA GPS input arrives with the next issue: nav.source: nmea.)
mavlink:
  sysid: 1
  links:
    - udpout:192.168.1.10:14550      # the GCS laptop (QGroundControl listens on 14550)
    - /dev/ttyUSB0,57600              # SiK telemetry radio (device,baud)
  tlog: true
  params_per_service: 5               # pace PARAM_VALUE streams on the radio
nav:
  source: mavlink
  url: /dev/ttyAMA0,115200            # navigation computer sending GLOBAL_POSITION_INT + ATTITUDE
  clock: monotonic                    # the boat's own clock
  stale_after_s: 1.0
  source_sysid: 250
can:
  interface: socketcan
  channel: can0
  bitrate_bps: 1000000                # set with `ip link set can0 up type can bitrate 1000000`
can_servo:
  node_id: 10
  servo_node_id: 20
  actuator_id: 0
controller:
  preset: default
modes:
  initial_mode: 4                     # HOLD
  manual_rudder_max_deg: 30.0
failsafe:
  gcs_enable: true
  gcs_timeout_s: 5.0
state_dir: /var/lib/autopilot
logs_dir: /var/log/autopilot
