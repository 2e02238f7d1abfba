# The mission set of docs/results.md ("Mission set"), the harder set (current 1.5 m/s, wind 15 m/s, the paper's waves):
# 50 generated missions (hil.missions, seed 1) x 5 variants = 250 lockstep runs.
#   .venv/bin/hil campaign configs/campaigns/track_hard.yaml --out out/campaigns/track_hard
# The same missions and variants as tools/mission_set.py (tools/results.py --missions 50),
# which makes the tables of docs/results.md; either gives the same runs.
name: track_hard
scenario: ../scenarios/track_hard.yaml
missions:
  generated: {count: 50, seed: 1}
sampling: {mode: grid, seed: 1}
variants:
  new default: []
  new default n=0: [controller.guidance.prediction_steps=0]
  heavy_weather preset: [controller.preset=heavy_weather]
  polyline default (before): [controller.guidance.track=polyline, controller.guidance.weight_future=0.1,
                              controller.guidance.sideslip_filter_s=30, controller.heading.kp_per_s2=0.005,
                              controller.heading.kd_per_s=0.1414, controller.heading.reference_rudder_deg=0]
  ILOS+PID on the planned track: {controller.guidance.law: ilos, controller.heading.law: pid}
report:
  metrics: [track.turn_dev_max_m, track.turn_dev_settled_max_m, track.straight_xte_rms_m, track.straight_xte_max_m,
            track.polyline_overshoot_max_m, track.corner_cut_max_m, track.rudder_at_limit_fraction,
            track.mission_rudder_rms_deg, track.waypoints_passed, track.mission_time_s]
