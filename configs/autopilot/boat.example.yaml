# A boat: companion computer (Raspberry Pi class) with a telemetry radio, a GCS over
# Wi-Fi/Ethernet, position from a MAVLink navigation source on a serial port, and the
# rudder servo on can0. Copy, adapt, and run:  autopilot --config /etc/autopilot/boat.yaml
# For a GPS compass / GNSS receiver speaking NMEA 0183, use the nmea nav section below instead.
mavlink:
  sysid: 1
  links:
    - udpout:192.168.1.10:14550      # the GCS laptop (QGroundControl listens on 14550)
    - /dev/ttyUSB0,57600              # SiK telemetry radio (device,baud)
  tlog: true
  params_per_service: 5               # pace PARAM_VALUE streams on the radio
  # MAVLink 2 signing (docs/mavlink.md "Signing"): the same key in every ground station.
  #   .venv/bin/python tools/signing_key.py /etc/autopilot/signing.key   (asks for the passphrase)
  # signing:
  #   key_file: /etc/autopilot/signing.key   # 64 hex characters, mode 600, never logged
  #   required: true                         # false: unsigned read-only requests may watch
nav:
  source: mavlink
  url: /dev/ttyAMA0,115200            # navigation computer sending GLOBAL_POSITION_INT + ATTITUDE
  clock: monotonic                    # the boat's own clock
  stale_after_s: 1.0
  source_sysid: 250
# NMEA 0183 instead (docs/nmea.md): a satellite compass on a USB-RS422 adapter. Replace the
# nav section above with this one. Heading: THS/HDT > HDG > HDM (+ variation); position: GGA/RMC/GLL.
# nav:
#   source: nmea
#   url: /dev/serial/by-id/usb-FTDI_USB-RS422-if00-port0,38400   # DEVICE,BAUD (4800 for old gear)
#   # url: udpin:0.0.0.0:10110      # a multiplexer broadcasting NMEA over UDP
#   # url: tcp:192.168.1.20:10110   # a multiplexer/GPS server over TCP (we connect, and reconnect)
#   # url: socket://192.168.1.20:10110  # the same as tcp:, pyserial's name for it
#   clock: monotonic                 # required with nmea
#   nmea:                            # the NMEA source's own settings (docs/nmea.md)
#     position_max_age_s: 3.0        # no valid fix this long: no position
#     heading_max_age_s: 0.5         # a 10 Hz compass; 1.5 for a 1 Hz gyro
#     require_checksum: true
#     variation_deg: null            # E positive; only for HDM/HDG when no RMC/HDG variation arrives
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
  heavy_sea: warn                     # AUTO_HEAVY: rudder at its stop in AUTO -> name heavy_weather's
  #  heavy_sea: set                   #   two parameters; set: set them too (nobody watching)
failsafe:                             # docs/reliability.md; each is a parameter (FS_*)
  nav_action: hold                    # FS_EKF_ACTION: position/heading lost in AUTO/GUIDED/RTL -> HOLD
  nav_rudder: amidships               # FS_NAV_RUDDER: rudder in that HOLD (or: hold, where it is)
  nav_resume: when_asked              # FS_NAV_RESUME: stay in HOLD until a mode is set (or: automatic)
  nav_resume_delay_s: 3.0             # FS_NAV_RES_S: with automatic, position back this long first
  gcs_enable: disabled                # FS_GCS_ENABLE: GCS loss in AUTO continues, as boats do
  #  gcs_enable: enabled              #   -> FS_ACTION after gcs_timeout_s (continue_auto: not in AUTO)
  gcs_timeout_s: 5.0                  # FS_GCS_TIMEOUT
  action: hold                        # FS_ACTION on GCS loss: hold, rtl (HOLD if refused) or none
state_dir: /var/lib/autopilot
logs_dir: /var/log/autopilot
