# CPG trot on the ground (paper Sec. 2.B: foot trajectories with intuitive step length and
# height, position/velocity/acceleration planned analytically and fed forward). Not one of the
# paper's experiments: a check that the same compliance law and feed-forward walk the robot.
# The body weight is shared among the stance legs in the feed-forward (contact switches).
kind: experiment
name: trot
type: locomotion
description: "CPG trot (6 cm steps, 0.4 s period) with the nonlinear controller"
backend: sim
setup: {base: free}
duration_s: 4.0
ci_duration_s: 2.0
controllers: [nonlinear]
trajectory: {type: cpg, gait: trot, step_length_m: 0.06, step_height_m: 0.04, period_s: 0.4, duty_factor: 0.6}
inputs:
  settle_s: 0.5
  body_weight_ff: 1.0
criteria:
  upright: {min: 1, claim: "the robot trots without falling"}
  speed_mps: {min: 0.05, claim: "it moves forward"}
