# Paper Sec. 4.B, Fig. 8: suspended-leg radial position tracking. The trunk is held in the air
# (gravity only, no ground contact); each foot follows a radial sinusoid. Paper: error
# +-4.4 mm (linear 750 N/m) vs +-3.6 mm (nonlinear 500+500 N/m). Amplitude and frequency are not
# in the paper: we use 3 cm at 1 Hz.
kind: experiment
name: sine_tracking
type: sine_tracking
description: "Suspended-leg radial sine tracking, linear 750 vs nonlinear 500+500 (paper Fig. 8)"
backend: sim
setup: {base: fixed, base_height_m: 0.8}
duration_s: 3.5
ci_duration_s: 2.5
controllers: [nonlinear-500-500, linear-750]
trajectory: {type: radial_sine, amplitude_m: 0.03, freq_hz: 1.0, legs: [0, 1, 2, 3]}
inputs:
  settle_s: 0.5
criteria:
  tracking_err_max_m: {max: 0.01, claim: "mm-level radial tracking (paper: +-4.4 mm linear, +-3.6 mm nonlinear)"}
