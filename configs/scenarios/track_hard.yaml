# The harder condition set of the mission-set evaluation (docs/results.md, "Mission set"):
# the paper's disturbances with current 1.5 m/s and wind 15 m/s; the paper's waves unchanged
# (at 1.5 m amplitude the wave-drift model already overpowers the rudder on straights).
# The waypoints are the paper's Table 2 mission; a campaign replaces them (and the initial
# state) with each generated mission's (hil.missions.mission_overrides).
name: track_hard
seed: 1
vessel: ../vessels/yupeng.yaml
duration_s: 4500.0
after_finish_s: 60.0
plant_step_s: 0.1
controller_period_s: 0.1
initial: {north_m: 0.0, east_m: 100.0, heading_deg: 0.0, u_mps: 7.2, v_mps: 0.0, r_deg_s: 0.0}
waypoints:
  - [0.0, 0.0]
  - [1000.0, 0.0]
  - [3000.0, 2000.0]
  - [6000.0, 2000.0]
  - [8000.0, 5000.0]
  - [19000.0, 5000.0]
environment:
  wind: {enabled: true, speed_mps: 15.0, direction_from: {mean_deg: 45.0, amplitude_deg: 30.0, omega_rad_s: 0.02}}
  current: {enabled: true, speed_mps: 1.5, direction_to: {mean_deg: 45.0, amplitude_deg: 10.0, omega_rad_s: 0.005}}
  waves: {enabled: true, length_m: 83.0, amplitude_m: 1.0, encounter_angle: {mean_deg: 135.0, amplitude_deg: -30.0, omega_rad_s: 0.02}}
sensors: {heading_deg: 0.05, yaw_rate_deg_s: 0.01, position_m: 0.5}
controller:
  preset: default
