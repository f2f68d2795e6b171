# Paper Sec. 4.A, Fig. 7: PI torque-controller performance. The leg's load side is locked
# (the paper fixes the joint); the knee motor still works against the wire. A sinusoidal
# torque reference at the 1 kHz outer-loop rate goes to the 5 kHz inner PI loop (current PI,
# 20 Hz first-order filter, saturation). The paper gives neither frequency nor amplitude.
kind: experiment
name: pi_torque
type: pi_torque
description: "Inner-loop PI torque tracking with the joint locked (paper Fig. 7)"
backend: sim
setup: {base: fixed, lock_load_joints: true}
duration_s: 2.0
ci_duration_s: 1.0
controllers: []          # the outer loop sends the torque reference directly
trajectory: {type: hold}
inputs:
  joint: 2               # FL knee: the wire-driven joint
  freq_hz: 5.0
  amplitude_Nm: 10.0
  offset_Nm: 0.0
criteria:
  torque_gain: {min: 0.9, max: 1.1, claim: "the PI torque loop follows the reference (Fig. 7)"}
  torque_err_rms_Nm: {max: 1.5, claim: "tracking error is small compared with the 10 Nm amplitude"}
