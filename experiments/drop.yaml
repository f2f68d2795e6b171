# A fair version of the impact experiment: every controller lands the same impact. The robot
# starts 15 cm above its standing height (legs at the nominal pose, no push) and falls onto
# its four feet at once; metrics as in `impact`, the standing height being where it settles
# (every controller touches down at the same speed: the equal landing the comparison needs).
# In `impact` the push goes through the controller, so each controller jumps to a different
# height (see docs/RESULTS.md); here the landing energy is the same for all of them.
kind: experiment
name: drop
type: drop
description: "Drop from 15 cm onto four feet: the same impact for every controller"
backend: sim
setup: {base: free}
duration_s: 2.0
ci_duration_s: 1.5
controllers: [nonlinear, linear-hs-ld, linear-hs-hd, linear-ls-ld, linear-ls-hd]
trajectory: {type: hold}
inputs:
  drop_height_m: 0.15
  compare_heights_m: [0.04, 0.08, 0.15]   # `scitdog compare -e drop`: three landing energies
  impact_window_s: 0.3    # the time-mean readings (knee_load_time_mean_*)
  landing_window_s: 1.0   # the landing window's cap (first touch until settled)
  knee_settle_band_rel: 0.1
  com_settle_band_m: 0.005
  body_weight_ff: 0.0     # paper: the springs carry the weight (1.0: a quarter of it per stance leg, feed-forward)
criteria:
  upright: {min: 1, claim: "the robot lands on its feet and stays upright"}
