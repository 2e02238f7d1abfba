# The robustness table of docs/results.md ("Robustness of the default preset"): the paper's
# mission (paper_prediction.yaml) with one change at a time, seeds 1-6 (sensor noise, gusts).
#   .venv/bin/hil campaign configs/campaigns/robustness_paper.yaml --out out/campaigns/robustness
name: robustness_paper
scenario: ../scenarios/paper_prediction.yaml
axes:
  seed: {range: [1, 6]}
sampling: {mode: grid, seed: 1}
variants:
  none: []
  calm water: ["environment={}"]
  wind 20 m/s: [environment.wind.speed_mps=20]
  current 2 m/s: [environment.current.speed_mps=2]
  heading noise 0.2 deg: [sensors.heading_deg=0.2]
  position noise 3 m: [sensors.position_m=3]
  wave amplitude 2 m: [environment.waves.amplitude_m=2]
report:
  metrics: [max_overshoot_m, xte_rms_m, track.turn_dev_max_m, track.straight_xte_rms_m,
            track.rudder_at_limit_fraction, track.mission_rudder_rms_deg, track.waypoints_passed]
