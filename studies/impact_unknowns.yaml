# yaml-language-server: $schema=study.schema.json
#
# When does nonlinear compliance win? (GitHub issue 21.) The paper's claim C4: the nonlinear
# controller gives a smaller knee-load peak AND a smaller COM change than every linear one. In
# this simulation it fails at the configured values, and its intervals are narrow because they
# cover sensor-noise seeds only. Below: the constants the verdict may hang on that the paper does
# not give (or that a builder cannot know without measuring), each with the range it could take
# and where that range comes from (paper | datasheet | open: nobody knows, our choice, see note).
#
#   scitdog sensitivity studies/impact_unknowns.yaml --json   # Morris screening, then Sobol indices
#   scitdog design studies/impact_unknowns.yaml --json        # the two controller families' Pareto fronts
#
# Every value reaches its runs as the --set it names (`scitdog check` validates every end of every
# range through the project's own validation). The protocol is the equal landing: every
# controller falls from the same height, so all touch down at the same speed.
kind: study
name: impact_unknowns
description: "Global sensitivity of C4 (nonlinear vs the best linear controller) over what the paper leaves open"
protocol:
  type: drop
  drop_height_m: 0.15        # the middle of the paper's landings (touchdown at 1.7 m/s)
  # short runs: the knee peak arrives within ms of the touch, the COM drop within ~0.3 s; at
  # 1.0 s the headline metrics of the five controllers are those of the 2 s file within 1 %
  # (the overdamped linear-ls-hd still creeps: 71.1 vs 71.8 mm; docs/BENCHMARKS.md)
  duration_s: 1.0
controllers:
  nonlinear: nonlinear
  linear: [linear-hs-ld, linear-hs-hd, linear-ls-ld, linear-ls-hd]
metrics: [knee_load_avg_peak_Nm, com_drop_from_ref_max_m]
practical_rel: 0.05          # C4: smaller by more than 5 % on both metrics than every linear controller

parameters:
  # ---- the nonlinear controller's schedules (paper eqs. (11), (12): kc not given)
  kc:
    key: controller.stiffness.kc
    distribution: loguniform
    range: [5, 60]
    unit: 1/m
    source: open
    note: >-
      sech stiffness width, not in the paper; configured 30 (halves the sech term at a 4.4 cm
      compression), but the stand alone sags ~55 mm, so kc sets the stiffness the robot stands and
      lands at (kc = 10 gave the COM half of C4 in a one-at-a-time review, kc = 60 lost it)
  kd_c:
    key: controller.damping.kc
    distribution: loguniform
    range: [1, 20]
    unit: s/m
    source: open
    note: "erf damping rate constant, not in the paper; configured 5 (0.84 of the range at 0.2 m/s)"
  # ---- the feed-forward
  body_weight_ff:
    key: inputs.body_weight_ff
    distribution: choice
    choices: [0.0, 1.0]
    source: open
    note: >-
      a body-weight feed-forward on the stance legs, off or on; the paper reads as if the springs
      carry the weight (K_vs reduces the steady-state error) but does not say; removes the static
      sag that the COM metric includes
  # ---- the actuator (not in the paper)
  gear_ratio:
    key: robot.motor.gear_ratio
    distribution: uniform
    range: [6, 10]
    source: open
    note: "quasi-direct-drive stages of this torque class are 6:1 to 10:1; configured 9 (the reflected rotor inertia grows with its square)"
  rotor_inertia:
    key: robot.motor.rotor_inertia_kgm2
    distribution: loguniform
    range: [6.0e-5, 2.4e-4]
    unit: kg m^2
    source: open
    note: "configured 1.2e-4 (9.7e-3 kg m^2 at the output); x0.5 to x2"
  coulomb:
    key: [robot.motor.tau_cfm_Nm, robot.motor.tau_cfl_Nm]
    mode: scale
    distribution: uniform
    range: [0.0, 3.0]
    source: open
    note: "Coulomb friction of motor+gearbox (0.2 Nm) and joint bearing (0.05 Nm) times this factor; the controller compensates what it believes is there (the same values)"
  viscous:
    key: [robot.motor.B_m, robot.motor.B_l]
    mode: scale
    distribution: uniform
    range: [0.0, 3.0]
    source: open
    note: "viscous friction of motor+gearbox (0.05 Nm s/rad) and joint bearing (0.01-0.02) times this factor"
  # ---- the knee wire (paper eq. (10))
  K_w:
    key: robot.wire.K_w
    distribution: loguniform
    range: [30, 3000]
    unit: Nm/rad
    source: open
    note: >-
      not in the paper; two 1 mm strands on 20 mm pulleys give ~1.5e3, configured 3000, at which
      eq. (10) changes nothing (radial 2.8e5 N/m against K_des <= 1e3 N/m); at 30 Nm/rad
      (radial 2.8e3 N/m) the compensation raises the commanded stiffness by half
  # ---- the ground (the simulator's soft contact; a real floor is unknown)
  contact_timeconst:
    key: robot.sim.contact_solref[0]
    distribution: loguniform
    range: [0.002, 0.02]
    unit: s
    source: open
    note: "contact stiffness as MuJoCo's time constant: 2 ms (hard floor) to 20 ms (MuJoCo's default, soft); configured 4 ms"
  contact_dampratio:
    key: robot.sim.contact_solref[1]
    distribution: uniform
    range: [0.5, 1.5]
    source: open
    note: "contact damping ratio; configured 1 (critical)"
  contact_dmin:
    key: robot.sim.contact_solimp[0]
    distribution: uniform
    range: [0.7, 0.95]
    source: open
    note: "contact impedance at zero penetration (solimp d0); configured 0.9"
  foot_friction:
    key: robot.sim.friction
    distribution: uniform
    range: [0.4, 1.2]
    source: open
    note: "foot-ground friction coefficient; configured 0.8"
  # ---- the sensors
  sensor_noise:
    key: [robot.sensors.encoder_noise_rad, robot.sensors.imu_noise_gyro_radps, robot.sensors.imu_gyro_bias_radps,
          robot.sensors.imu_tilt_noise_rad, robot.sensors.imu_tilt_bias_rad, robot.sensors.imu_noise_acc_mps2,
          robot.inner_loop.current_noise_A]
    mode: scale
    distribution: uniform
    range: [0.0, 3.0]
    source: datasheet
    note: "every noise and bias of encoder (AS5047P class), IMU (BMI088 / VN-100 class) and current sensor times this factor (configs/robot.yaml cites the datasheet figures)"
  latency:
    key: robot.sensors.latency_cycles
    distribution: integer
    range: [0, 3]
    unit: cycles
    source: open
    note: "sensor-to-command latency in 1 kHz cycles; configured 1 (the CAN reply used in the next cycle)"

sensitivity:
  seed: 21
  morris: {trajectories: 8, levels: 4, seeds: 1, bootstrap: 1000}
  sobol: {base_samples: 32, seeds: 2, bootstrap: 1000, level: 0.95, screen_top: 6}

design:
  budget: 96                 # trials per family: the same number of evaluations for each (6 NSGA-II generations)
  sampler: nsga2
  population: 16
  seeds: 3                   # the same three noise seeds for every trial (paired)
  seed: 21
  families:
    linear:
      controller: linear-hs-ld
      parameters:
        K_vs: {key: controller.stiffness.k, distribution: uniform, range: [250, 2000], unit: N/m, source: paper,
               note: "constant stiffness over the nonlinear schedule's whole span (K_vs1 to K_vs1 + K_vs2 below); the paper's gains are 500 and 1000"}
        K_d: {key: controller.damping.k, distribution: uniform, range: [20, 300], unit: N s/m, source: paper,
              note: "constant damping over the nonlinear schedule's span; the paper's gains are 50 and 150"}
    nonlinear:
      controller: nonlinear
      parameters:
        K_vs1: {key: controller.stiffness.k1, distribution: uniform, range: [250, 1000], unit: N/m, source: paper,
                note: "the sech stiffness' floor (paper: 500)"}
        K_vs2: {key: controller.stiffness.k2, distribution: uniform, range: [0, 1000], unit: N/m, source: paper,
                note: "its height above the floor (paper: 500)"}
        kc: {key: controller.stiffness.kc, distribution: loguniform, range: [5, 60], unit: 1/m, source: open,
             note: "its width (not in the paper)"}
        K_d1: {key: controller.damping.k1, distribution: uniform, range: [20, 150], unit: N s/m, source: paper,
               note: "the erf damping's floor (paper: 50)"}
        K_d2: {key: controller.damping.k2, distribution: uniform, range: [0, 150], unit: N s/m, source: paper,
               note: "its height (paper: 100)"}
        kd_c: {key: controller.damping.kc, distribution: loguniform, range: [1, 20], unit: s/m, source: open,
               note: "its rate constant (not in the paper)"}
