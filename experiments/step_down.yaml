# An unexpected step down (issue 15, "unknown ground"): the robot trots from the settled stand
# on a level that ends 0.8 m ahead of the trunk's start (beyond the front feet's reach at the
# start); the ground beyond is terrain_height_m lower. The controller plans flat ground and is
# not told. Metrics (gait.py::terrain_metrics): fell, the knee load peak at the first contact
# on the new level, trunk height above the stance feet and attitude deviation, recovery time.
# `scitdog compare linear nonlinear -e step_down --seeds 10` gives intervals (study) at the
# heights 2, 4 and 6 cm (compare_heights_m; `scitdog run step_down` runs terrain_height_m).
# Short on purpose (a 10-seed x 5-controller x 3-height study is 150 runs): at 0.6 m/s the front feet
# reach the edge about 0.8 s (more than a period of measured gait before it) after the gait
# starts, the rear feet about 1.7 s after.
kind: experiment
name: step_down
type: terrain
description: "trot at 0.6 m/s over an unexpected 4 cm step down"
backend: sim
setup: {base: free}
duration_s: 3.2
ci_duration_s: 3.0       # CI: over CAN (1 s soft start, gait from ~1.85 s) the front feet still reach the step
controllers: [nonlinear]
trajectory: {type: cpg, gait: trot, step_length_m: 0.09, step_height_m: 0.05, period_s: 0.3, duty_factor: 0.5}
inputs:
  settle_s: 0.3
  terrain: step
  terrain_x_m: 0.8
  terrain_height_m: -0.04
  compare_heights_m: [-0.02, -0.04, -0.06]
log: {inner: false}       # the study's runs stay small and fast (no 5 kHz firmware channel)
criteria:
  fell: {max: 0, claim: "the robot does not fall down an unexpected 4 cm step"}
