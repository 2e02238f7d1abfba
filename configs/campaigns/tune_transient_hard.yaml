# Tuning of the arranged transient (controller.heading.reference_rudder_deg, docs/results.md
# "Tuning", step 6) on missions the evaluation set does not hold: 20 generated missions of
# seed 2 (the mission set of docs/results.md is seed 1), the harder set.
#   .venv/bin/hil campaign configs/campaigns/tune_transient_hard.yaml --out out/campaigns/tune_transient_hard
name: tune_transient_hard
scenario: ../scenarios/track_hard.yaml
missions:
  generated: {count: 20, seed: 2}
sampling: {mode: grid, seed: 1}
variants:
  no transient: [controller.heading.reference_rudder_deg=0]
  td 10: [controller.heading.reference_rudder_deg=10]
  td 15: [controller.heading.reference_rudder_deg=15]
  td 20: [controller.heading.reference_rudder_deg=20]
  td 25: [controller.heading.reference_rudder_deg=25]
  td 30: [controller.heading.reference_rudder_deg=30]
  td 20 h0 0.1: [controller.heading.reference_rudder_deg=20, controller.heading.reference_filter_s=0.1]
  td 20 h0 5: [controller.heading.reference_rudder_deg=20, controller.heading.reference_filter_s=5]
report:
  metrics: [track.turn_dev_max_m, track.turn_dev_settled_max_m, track.straight_xte_rms_m, track.straight_xte_max_m,
            track.rudder_at_limit_fraction, track.mission_rudder_rms_deg, track.waypoints_passed, track.mission_time_s]
