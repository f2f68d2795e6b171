# Controllers by name: the paper's gain sets, Cartesian (the diagonal of K_vs,m and K_d,m in
# paper eq. (9)), N/m and N s/m. Schedules act on the leg's radial error e_r (m) and radial rate
# error edot_r (m/s). `scitdog controllers` lists them; `scitdog stability NAME` analyses one.
#   constant:    K = k
#   sech:        K = k1 + k2 sech(kc e_r)                 paper eq. (11), K in [k1, k1+k2]
#   erf:         K = k1 + k2 (1 + erf(-kc edot_r)) / 2    paper eq. (12), K in [k1, k1+k2]
#   exponential: K = k (exp(|e_r| / e_unit_m) - 1)        paper Fig. 6
# wire_compensation: command K_vs = K_des K_w / (K_w - K_des), paper eq. (10), with the knee
# wire stiffness mapped to the radial direction at the nominal stance.
# kc values are not in the paper: kc = 30 1/m halves the sech term at e_r = 4.4 cm (a typical
# landing compression), kc = 5 s/m puts erf at 0.84 of its range at 0.2 m/s rate error.
kind: controllers
controllers:
  # ---- impact mitigation (paper Sec. 4.C, Figs. 9-11)
  linear-hs-ld:
    description: "linear, high stiffness, low damping (K_vs 1000 N/m, K_d 50 N s/m; paper: red)"
    stiffness: {type: constant, k: 1000}
    damping: {type: constant, k: 50}
  linear-hs-hd:
    description: "linear, high stiffness, high damping (1000 N/m, 150 N s/m; paper: green)"
    stiffness: {type: constant, k: 1000}
    damping: {type: constant, k: 150}
  linear-ls-ld:
    description: "linear, low stiffness, low damping (500 N/m, 50 N s/m; paper: blue)"
    stiffness: {type: constant, k: 500}
    damping: {type: constant, k: 50}
  linear-ls-hd:
    description: "linear, low stiffness, high damping (500 N/m, 150 N s/m; paper: yellow)"
    stiffness: {type: constant, k: 500}
    damping: {type: constant, k: 150}
  nonlinear:
    description: "nonlinear: sech stiffness 500-1000 N/m, erf damping 50-150 N s/m (paper: black)"
    stiffness: {type: sech, k1: 500, k2: 500, kc: 30}
    damping: {type: erf, k1: 50, k2: 100, kc: 5}
  # ---- suspended-leg position tracking (paper Sec. 4.B, Fig. 8). The paper gives no damping
  # for this pair; both use the same constant 20 N s/m so the comparison isolates stiffness.
  linear-750:
    description: "tracking, linear stiffness 750 N/m"
    stiffness: {type: constant, k: 750}
    damping: {type: constant, k: 20}
  nonlinear-500-500:
    description: "tracking, sech stiffness K_vs1 = 500, K_vs2 = 500 N/m"
    stiffness: {type: sech, k1: 500, k2: 500, kc: 30}
    damping: {type: constant, k: 20}
  # ---- virtual spring characteristic (paper Fig. 6). e_r's unit in 125 (e^|e_r| - 1) is not
  # stated. Fig. 6 presses one leg by hand with each spring over the same stroke (4 cm here):
  #   e_r in m:  K(4 cm) = 5.1 N/m,  F = 0.20 N  (15x softer than the linear spring's 3 N)
  #   e_r in dm: K(4 cm) = 61 N/m,   F = 2.5 N   (the linear 75 N/m spring: 3 N; they cross at 4.7 cm)
  #   e_r in cm: K(4 cm) = 6.7 kN/m, F = 268 N   (a 27 kg press by hand, 90x the linear spring)
  # Only the decimetre reading puts both springs of the figure at the same scale under the same
  # hand, so e_unit_m = 0.1 (until session 5 this read centimetres; docs/RESULTS.md says what
  # each reading gives).
  spring-linear-75:
    description: "virtual spring, linear 75 N/m (Fig. 6a)"
    stiffness: {type: constant, k: 75}
    damping: {type: constant, k: 5}
  spring-exp:
    description: "virtual spring, exponential 125 (e^|e_r/1dm| - 1) N/m (Fig. 6b)"
    stiffness: {type: exponential, k: 125, e_unit_m: 0.1}
    damping: {type: constant, k: 5}

# Groups: a name a user can type that means different controllers per experiment.
groups:
  linear:
    impact: [linear-hs-ld, linear-hs-hd, linear-ls-ld, linear-ls-hd]
    drop: [linear-hs-ld, linear-hs-hd, linear-ls-ld, linear-ls-hd]
    sine_tracking: [linear-750]
    spring_characteristic: [spring-linear-75]
    pi_torque: [linear-750]
    # the gaits and the unknown ground (experiments/gait.py): the impact's four linear controllers
    gait: [linear-hs-ld, linear-hs-hd, linear-ls-ld, linear-ls-hd]
    gait_ramp: [linear-hs-ld, linear-hs-hd, linear-ls-ld, linear-ls-hd]
    terrain: [linear-hs-ld, linear-hs-hd, linear-ls-ld, linear-ls-hd]
  nonlinear:
    impact: [nonlinear]
    drop: [nonlinear]
    sine_tracking: [nonlinear-500-500]
    spring_characteristic: [spring-exp]
    pi_torque: [nonlinear]
    gait: [nonlinear]
    gait_ramp: [nonlinear]
    terrain: [nonlinear]
  paper:
    impact: [linear-hs-ld, linear-hs-hd, linear-ls-ld, linear-ls-hd, nonlinear]
    drop: [linear-hs-ld, linear-hs-hd, linear-ls-ld, linear-ls-hd, nonlinear]
    sine_tracking: [linear-750, nonlinear-500-500]
    spring_characteristic: [spring-linear-75, spring-exp]
    pi_torque: [linear-750]
