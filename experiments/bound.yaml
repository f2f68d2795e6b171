# CPG bound on the ground (beyond the paper): front pair, then rear pair, half a period apart,
# with a planned flight between them (duty 0.4: 20 % of the period no foot is in stance). The
# gait starts from the settled stand (the impact protocol's settle detector); each stance leg
# adds a half-sine push making up the weight's impulse over the flight (inputs.flight_push).
kind: experiment
name: bound
type: gait
description: "CPG bound (8 cm steps, 0.3 s period, duty 0.4) from the settled stand"
backend: sim
setup: {base: free}
duration_s: 4.0
ci_duration_s: 2.8       # CI: room for the CAN backend's 1 s soft start + settling (gait from ~1.85 s over CAN)
controllers: [nonlinear]
trajectory: {type: cpg, gait: bound, step_length_m: 0.08, step_height_m: 0.04, period_s: 0.3, duty_factor: 0.4}
inputs:
  settle_s: 0.3
criteria:
  fell: {max: 0, claim: "the robot bounds without falling"}
  speed_mps: {min: 0.05, claim: "it moves forward"}
