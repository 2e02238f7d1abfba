# KVLCC2 tanker, MARIN free-running model L7 of SIMMAN 2008 (scale 1/45.714), MMG coefficients
# of Yasukawa & Yoshimura (2015, J. Mar. Sci. Technol. 20, 37-52) as transcribed identically by
# public implementations (e.g. ShipMMG/shipmmg) unless noted. Conditions of the reproduction
# targets of docs/vessels.md (KVLCC2):
# rho 1025, x_P' = -0.48, C_1/C_2 wake, U_0 = 1.179 m/s, n_P from self-propulsion
# (11.85 rps), rudder rate 15.68 deg/s (model scale of 2.32 deg/s full scale).
name: kvlcc2_l7
principal:
  length_m: 7.0
  beam_m: 1.27
  draft_m: 0.46            # rounded model draft used by the codes (0.455 exact scale)
  volume_m3: 3.27
  x_g_m: 0.25
  block_coefficient: 0.81
  rho_kg_m3: 1025.0
  k_zz_over_l: 0.25
  service_speed_mps: 1.179 # Fn 0.142 (15.5 kn full scale)
  length_overall_m: 7.12   # 325.5 m / 45.714, for windage only
added_mass:
  m_x: 0.022
  m_y: 0.223
  j_z: 0.011
hull:
  r_0: 0.022               # model-scale value
  x_vv: -0.040
  x_vr: 0.002
  x_rr: 0.011
  x_vvvv: 0.771
  y_v: -0.315
  y_r: 0.083
  y_vvv: -1.607
  y_vvr: 0.379
  y_vrr: -0.391
  y_rrr: 0.008
  n_v: -0.137
  n_r: -0.049
  n_vvv: -0.030
  n_vvr: -0.294
  n_vrr: 0.055
  n_rrr: -0.013
propeller:
  diameter_m: 0.216
  t_p: 0.220
  w_p0: 0.40
  k_0: 0.2931
  k_1: -0.2753
  k_2: -0.1385
  x_p_nd: -0.48            # from one transcription; ShipMMG uses -0.69 (docs/vessels.md)
  wake_model: c1c2
  c_1: 2.0                 # from one transcription (nikpau/mmgdynamics)
  c_2_pos: 1.6
  c_2_neg: 1.1
  revolutions_rps: null    # solved: self-propulsion at service speed
rudder:
  area_m2: 0.0539
  span_m: 0.345
  t_r: 0.387
  a_h: 0.312
  x_h_nd: -0.464
  x_r_nd: -0.5
  gamma_r_neg: 0.395
  gamma_r_pos: 0.640
  l_r_nd: -0.710
  epsilon: 1.09
  kappa: 0.50
  f_alpha: 2.747
windage:
  # Assumed, scaled from a loaded VLCC (A_F ~ 1200 m^2, A_L ~ 3600 m^2 full scale);
  # Blendermann (1994) "tanker, loaded" row. Not part of the validation.
  frontal_area_m2: 0.574
  lateral_area_m2: 1.72
  centroid_forward_m: -0.5
  c_dt: 0.70
  c_dl_bow: 0.90
  c_dl_stern: 0.55
  delta_b: 0.40
servo:
  angle_max_deg: 35.0
  rate_max_deg_s: 15.68    # SIMMAN model-scale rudder rate
