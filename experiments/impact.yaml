# Paper Sec. 4.C, Figs. 9-11: impact mitigation. The robot stands on four legs until it has
# settled to its own equilibrium; then a vertical force profile of the given peak and 200 ms is
# applied through the feed-forward controller (each leg pushes J^T f with its share of the force
# while its own foot is on the ground, so the robot jumps and lands level). Paper: the nonlinear
# controller gives both the smaller knee load peak and the smaller COM change; high linear gains
# a larger knee load, low ones a larger COM change. Metrics: scitdog_cli/experiments/impact.py,
# metrics_impact (the peak of the four-knee average load, the COM drop below the commanded
# height common to all controllers, and the touchdown speed every landing metric depends on).
kind: experiment
name: impact
type: impact
description: "Jump and land: knee load and COM deviation for 4 linear + 1 nonlinear controllers (paper Figs. 9-11)"
backend: sim
setup: {base: free}
duration_s: 5.5          # the longest run: settle timeout + after_push_s (runs end 1.25 s after the first touch)
ci_duration_s: 3.8       # CI: room for settle times up to ~1.3 s (measured: 0.75-2.0 s)
controllers: [nonlinear, linear-hs-ld, linear-hs-hd, linear-ls-ld, linear-ls-hd]
trajectory: {type: hold}
inputs:
  peak_N: 500
  push_duration_s: 0.2
  profile: half_sine
  # How "a vertical impulse of 200, 500 or 800 N peak" is read (the paper does not say): the
  # four legs' total or each leg's peak, with or without the body weight added to the push.
  # Measured with this model (5 controllers at 200 N, one seed): total 1 of 5 fly; total +
  # weight 3 of 5; per leg 5 of 5 (jumps 105-265 mm); per leg + weight 5 of 5. The paper's
  # robot jumps at all three peaks, so the default is the simplest reading under which every
  # controller flies at 200 N: per leg, no weight term (docs/RESULTS.md, "The push").
  push_peak_per: leg
  push_weight_term: false
  # settled start: the push begins once the COM moves slower than 2 mm/s (mean over 50 ms)
  # and every joint slower than 0.05 rad/s, not before settle_s; unsettled at 3 s = failed run.
  # (Coulomb friction and soft contacts keep a standing robot creeping at ~1-5 mm/s in bursts,
  # so the limit is met in the quiet moments; measured settle times 0.75-2.0 s.)
  settle_s: 0.5
  settle_timeout_s: 3.0
  settle_window_s: 0.05
  settle_com_speed_mps: 0.002
  settle_joint_speed_radps: 0.05
  push_shares: static_load   # each leg pushes with the fraction of the weight it stands on
  after_push_s: 2.5       # at most: push + the longest flight (~0.7 s) + the landing window
  body_weight_ff: 0.0     # paper: K_vs carries the weight (higher K_vs, less gravity sag)
  impact_window_s: 0.3    # the time-mean readings (knee_load_time_mean_*)
  landing_window_s: 1.0   # the landing window's cap (first touch until settled)
  knee_settle_band_rel: 0.1   # settled: the 4-knee average within 10 % of its static load
  com_settle_band_m: 0.005    # settled: the COM within 5 mm of its final height
  mode: feedforward
  compare_peaks_N: [200, 500, 800]   # the paper's three pushes (Figs. 9, 10, 11)
criteria:
  upright: {min: 1, claim: "the robot lands on its feet and stays upright"}
  wire_intact_landing: {min: 1, requires: flight, claim: "the knee wires carry the landing below their breaking torque"}
  wire_intact_flight: {min: 1, requires: flight, claim: "no knee wire breaks in flight"}
  com_drop_from_ref_max_m: {max: 0.15, requires: flight, claim: "the COM (leg-kinematics estimate) stays within 15 cm below the commanded standing height after landing"}
