# Scan of the rudder reserve's turn factor applied beyond a threshold of what the sea takes
# (controller.guidance.turn_reserve_factor_from_deg; docs/results.md "Tuning" step 10),
# on 20 missions of seed 2 (outside the seed-1 evaluation set), the hard condition set.
#   .venv/bin/hil campaign configs/campaigns/tune_reserve_from_hard.yaml --out out/campaigns/tune_reserve_from_hard
name: tune_reserve_from_hard
scenario: ../scenarios/track_hard.yaml
missions:
  generated: {count: 20, seed: 2}
sampling: {mode: grid, seed: 1}
variants:
  default: []
  f1.6: [controller.guidance.turn_reserve_turn_factor=1.6]
  f1.6 from 12: [controller.guidance.turn_reserve_turn_factor=1.6, controller.guidance.turn_reserve_factor_from_deg=12]
  f1.6 from 16: [controller.guidance.turn_reserve_turn_factor=1.6, controller.guidance.turn_reserve_factor_from_deg=16]
  f2.0 from 14: [controller.guidance.turn_reserve_turn_factor=2.0, controller.guidance.turn_reserve_factor_from_deg=14]
  f2.0 from 18: [controller.guidance.turn_reserve_turn_factor=2.0, controller.guidance.turn_reserve_factor_from_deg=18]
report:
  metrics: [track.turn_dev_max_m, track.turn_dev_settled_max_m, track.straight_xte_rms_m, track.straight_xte_max_m,
            track.rudder_at_limit_fraction, track.mission_rudder_rms_deg, track.waypoints_passed, track.mission_time_s,
            track.turn_replans]
