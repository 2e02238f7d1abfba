# A small campaign for the tests and docs/campaigns.md: 6 generated missions (2-3 legs, so each
# run is short) x 2 variants = 12 lockstep runs, the paper's disturbances with the wind speed
# drawn per mission. Under a minute on 2 cores:
#   .venv/bin/hil campaign configs/campaigns/smoke.yaml --out out/campaigns/smoke
name: smoke
scenario: ../scenarios/paper_prediction.yaml
missions:
  generated: {count: 6, seed: 7, legs_min: 2, legs_max: 3, leg_min_m: 1500.0, leg_max_m: 2500.0}
axes:
  environment.wind.speed_mps: {uniform: [5.0, 15.0]}
sampling: {mode: grid, seed: 3}
variants:
  default: []
  n0: [controller.guidance.prediction_steps=0]
