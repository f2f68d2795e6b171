# Rough ground (issue 15): a MuJoCo height field from 0.8 m ahead, a seeded random profile of
# independent 4 cm cells with heights uniform in [0, terrain_height_m] (2 cm here; the same
# terrain_seed gives the same ground); the controller plans flat ground.
kind: experiment
name: rough
type: terrain
description: "trot at 0.6 m/s over unknown rough ground (2 cm random height field)"
backend: sim
setup: {base: free}
duration_s: 4.0
ci_duration_s: 2.8       # CI: room for the CAN backend's 1 s soft start + settling (gait from ~1.85 s over CAN)
controllers: [nonlinear]
trajectory: {type: cpg, gait: trot, step_length_m: 0.09, step_height_m: 0.05, period_s: 0.3, duty_factor: 0.5}
inputs:
  settle_s: 0.3
  terrain: rough
  terrain_x_m: 0.8
  terrain_height_m: 0.02
  terrain_cell_m: 0.04
  terrain_seed: 1
log: {inner: false}
criteria:
  fell: {max: 0, claim: "the robot crosses 2 cm rough ground without falling"}
