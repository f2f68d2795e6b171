# Paper Sec. 4.C, Figs. 9-11: impact mitigation. The robot stands on four legs; a vertical force
# profile of the given peak and 200 ms is applied through the feed-forward controller (the legs
# push, J^T f shared among the stance legs), the robot jumps and lands. The impact starts when
# all four feet touch again. Paper: the nonlinear controller gives both the smaller average knee
# load and the smaller COM change; high linear gains a larger knee load, low ones a larger COM
# change.
kind: experiment
name: impact
type: impact
description: "Jump and land: knee load and COM deviation for 4 linear + 1 nonlinear controllers (paper Figs. 9-11)"
backend: sim
setup: {base: free}
duration_s: 2.5
ci_duration_s: 2.0
controllers: [nonlinear, linear-hs-ld, linear-hs-hd, linear-ls-ld, linear-ls-hd]
trajectory: {type: hold}
inputs:
  peak_N: 500
  push_duration_s: 0.2
  profile: half_sine
  settle_s: 0.5
  body_weight_ff: 0.0     # paper: K_vs carries the weight (higher K_vs, less gravity sag)
  impact_window_s: 0.3
  mode: feedforward
criteria:
  upright: {min: 1, claim: "the robot lands on its feet and stays upright"}
  com_deviation_max_m: {max: 0.15, claim: "the COM stays within 15 cm of its standing height after landing"}
