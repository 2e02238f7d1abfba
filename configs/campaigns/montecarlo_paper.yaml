# Monte-Carlo of the paper's prediction mission (Table 2 waypoints, paper_prediction.yaml):
# 500 sea states x 2 controllers = 1000 lockstep runs. Each sample draws the wind speed,
# the current speed and the wave amplitude, and takes its own seed (sensor noise, gusts);
# both variants sail the same 500 samples (a paired comparison). Directions and their
# slow oscillations stay the paper's. The ILOS + PID baseline is selected as in
# tools/results.py: ILOS guidance and the PID heading law of the default preset (its gains
# there were tuned by the scan of docs/results.md).
#   .venv/bin/hil campaign configs/campaigns/montecarlo_paper.yaml --out out/campaigns/montecarlo_paper
name: montecarlo_paper
scenario: ../scenarios/paper_prediction.yaml
axes:
  seed: {range: [1, 500]}
  environment.wind.speed_mps: {uniform: [5.0, 15.0]}
  environment.current.speed_mps: {uniform: [0.5, 1.5]}
  environment.waves.amplitude_m: {uniform: [0.5, 1.0]}
sampling: {mode: random, count: 500, seed: 2024}
variants:
  default: []
  ilos: [controller.guidance.law=ilos, controller.heading.law=pid]
report:
  metrics: [max_overshoot_m, xte_rms_m, xte_max_m, track.rudder_at_limit_fraction,
            rudder_rms_deg, waypoints_reached, sim_time_s]
