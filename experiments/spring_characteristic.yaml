# Paper Fig. 6: the virtual spring characteristic. The trunk is held at standing height and a
# plate under one foot compresses that leg slowly (quasi-static); force vs radial deviation is
# compared with the desired characteristic F = K(e_r) e_r, with and without the wire
# compensation of paper eq. (10).
kind: experiment
name: spring_characteristic
type: spring_characteristic
description: "Virtual spring characteristic, linear 75 N/m and exponential (paper Fig. 6)"
backend: sim
setup: {base: fixed, press_leg: 0}
duration_s: 4.0
ci_duration_s: 3.0
controllers: [spring-linear-75, spring-exp]
trajectory: {type: hold}
inputs:
  leg: 0
  compression_m: 0.04
  speed_mps: 0.015
  settle_s: 0.5
  wire_compensation: [true, false]
criteria:
  spring_force_err_rel: {max: 0.15, claim: "the virtual spring follows the desired characteristic (Fig. 6)"}
