# Trot speed ramp (beyond the paper; issue 15): the commanded speed (the CPG's stance speed
# L / (duty T)) starts at 0.25 m/s and rises by 0.25 m/s every 2 s, the step length changing per
# leg at mid-stance, up to 4 m/s or a fall (trunk tilt > inputs.fall_tilt_rad ends the run).
# 4 m/s is beyond what the legs can reach at this period (L = 0.6 m for 0.35 m legs): the ramp
# ends in a fall, so the top is found, not the limit. Each stage reports the reached speed (mean
# COM speed over the stage's second half): stage<k>_cmd_mps / stage<k>_speed_mps, speed_top_mps.
# The top STABLE speed (speed_cmd_stable_mps, gait.py::gait_metrics): the highest stage that, with
# every stage before it, ended upright and tilted less than inputs.stable_tilt_rad, and that
# itself reached at least inputs.stable_speed_ratio of its command. `scitdog compare linear nonlinear -e trot_speed`
# runs every controller with the balance off and on (inputs.compare_balance).
kind: experiment
name: trot_speed
type: gait_ramp
description: "trot speed ramp: +0.25 m/s every 2 s from 0.25 m/s to 4 m/s or a fall"
backend: sim
setup: {base: free}
duration_s: 34.0          # settle (<= 1.5 s) + 16 stages x 2 s
ci_duration_s: 6.0        # two stages after the settled start, also over CAN (1 s soft start): the criterion holds in CI
controllers: [nonlinear]
# 0.3 s period, duty 0.5: L = v x 0.15 s (0.0375 m at 0.25 m/s, 0.3 m at 2 m/s)
trajectory: {type: cpg, gait: trot, step_length_m: 0.0375, step_height_m: 0.05, period_s: 0.3, duty_factor: 0.5}
inputs:
  settle_s: 0.3
  ramp_step_mps: 0.25
  ramp_stage_s: 2.0
  ramp_max_mps: 4.0
  stable_tilt_rad: 0.3      # 17 deg: a definition of "stable", not a tuned number
  stable_speed_ratio: 0.8   # the stage must reach 80 % of its command
  compare_balance: [false, true]
  # Stance-phase balance (beyond the paper; scitdog_cli/control/balance.py), off here; `compare`
  # and `--set inputs.balance.enabled=true` switch it on. A virtual model: PD on the trunk height
  # above the stance feet (leg kinematics + IMU) and on roll/pitch (IMU), the wrench distributed
  # over the stance feet by the pseudo-inverse, added as J^T f. The gains are set from the trunk,
  # not tuned on the ramp:
  balance:
    enabled: false
    kp_height_Npm: 1000.0   # about one leg's virtual spring (K_vs 500-1000 N/m)
    kd_height_Nspm: 100.0   # damping ratio ~0.4 on the 15 kg trunk alone (2 x 0.4 x sqrt(1000 x 15))
    kp_att_Nmprad: 200.0    # pitch: ~2.7 Hz on the trunk's ~0.7 kg m^2 (10.2 kg box + 4 x 1.2 kg legs at the hips)
    kd_att_Nmsprad: 15.0    # pitch damping ratio ~0.6 (2 x 0.6 x 2 pi 2.7 x 0.7); roll (~0.1 kg m^2) overdamped
    kp_speed_Nspm: 0.0      # no speed term: the CPG's stance sweep sets the speed
    height_m: 0.0           # 0: the nominal stand's height (hips above the nominal feet, 0.27 m)
    max_force_N: 60.0       # per foot, below the 74 N of body weight each trot foot carries (feet keep pushing)
  # Raibert foot placement (beyond the paper), off: touchdown at T_stance/2 v + k_v (v - v_cmd)
  # from the stroke centre, v from the stance legs' kinematics (low-passed), clipped.
  foot_placement:
    enabled: false
    k_v_s: 0.05             # a typical Raibert gain: 1 m/s too fast moves the foot 5 cm further
    max_offset_m: 0.05      # the leg's reach beyond the CPG's stroke (0.3 m at 2 m/s) is small
    velocity_filter_hz: 10.0   # first order: smooths the jumps of the estimate at each stance switch
log: {inner: false}       # 34 s at 5 kHz is large; the cost of transport needs /inner (run trot for it)
criteria:
  speed_cmd_top_mps: {min: 0.5, claim: "the trot holds at least 0.5 m/s commanded without falling"}
