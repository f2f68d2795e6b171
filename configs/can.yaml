# SCIT Dog CAN map: buses, motors, safety limits. Validated by the project's one schema
# (scitdog_cli.config.can_schema: unknown or missing keys are errors), then by each motor
# protocol's own rules and the bus budget (scitdog_cli.backends.can.config); limits are
# cross-checked against configs/robot.yaml before anything moves. `scitdog check` runs all of it.
# Units: SI (rad, rad/s, Nm, Nm/rad, Nm s/rad, s). Motor-side values are the motor's own units.
kind: can

rate_hz: 1000            # host loop; must equal robot.yaml outer_loop.rate_hz
master_id: 0             # MIT replies come to this CAN id; byte 0 carries the motor id

# One bus per leg, as Mini Cheetah. Bus budget (the loader checks it against
# safety.reply_window_s): a CAN 2.0 frame with n data bytes is 47 + 8n bits plus at most
# (34 + 8n - 1) // 4 stuff bits, so an 8-byte command is 135 bits and a 6/7/8-byte reply
# 115/125/135 bits; 3 motors with 8-byte replies are 3 x 270 = 810 bits = 0.81 ms a cycle at
# 1 Mbit/s (bgkatz's 7-byte replies: 3 x 260 = 780 bits). 12 motors on one bus cannot run at 1 kHz.
# `--can-interface` changes `interface` only; `--can-channel FL=can4` moves one bus.
# restart_ms, txqueuelen: what the SocketCAN interface must be set to (preflight reads the
# link with `ip -details -statistics -json link show` and refuses with the fixing command otherwise):
# the kernel restarts a bus-off controller after restart_ms (100 ms: the motors' 25 ms
# watchdog has long zeroed their torque by then); 10 is the kernel's default TX queue.
# `protocol:` / `model:` on a bus sets the protocol / model of its motors (a motor's own wins).
# sample_point: accepted range of the controller's sample point (checked when the driver
# reports it; default [0.7, 0.9]).
# `options` go to can.Bus() unchanged (receive filters are set by the backend).
buses:
  - {name: FL, interface: socketcan, channel: can0, bitrate: 1000000, restart_ms: 100, txqueuelen: 10}
  - {name: FR, interface: socketcan, channel: can1, bitrate: 1000000, restart_ms: 100, txqueuelen: 10}
  - {name: RL, interface: socketcan, channel: can2, bitrate: 1000000, restart_ms: 100, txqueuelen: 10}
  - {name: RR, interface: socketcan, channel: can3, bitrate: 1000000, restart_ms: 100, txqueuelen: 10}

# Firmware facts per motor type: a motor's `model:` (its own, its bus's, or motor_defaults')
# names one of these presets; the preset is the base of the motor's keys (protocol, ranges,
# reply length), motor_defaults and the motor's own keys override it (ranges range by range).
# The scaling ranges CANNOT be read back over CAN (except Damiao's PMAX/VMAX/TMAX, which
# preflight reads and compares): a mismatch silently rescales every torque, so keep them equal
# to what is flashed in each motor. Sources: bgkatz = github.com/bgkatz/motorcontrol at
# 3586419 (2023-07-18, the current firmware); TMotorCANControl = github.com/neurobionics/
# TMotorCANControl, src/TMotorCANControl/mit_can.py MIT_Params; AK manual = CubeMars "AK Series
# Actuator Driver Manual" V1.0.8, 5.3 MIT power mode; DM_CAN = github.com/cmjang/
# DM_Control_Python DM_CAN.py (Damiao's register protocol and per-model limits).
models:
  mini-cheetah:          # bgkatz motorcontrol (Mini Cheetah boards), the values it uses with an empty flash
    protocol: mit
    firmware: bgkatz
    reply_variant: polled    # stm32f4xx_it.c can_tx_rx(): CAN is read in the 40 kHz loop since d50aedd
                             #   (2022-06-19, "disabled CAN RX interrupt"); the reply carries
                             #   i_mag_max*KT*GR (largest i_q since the last command) and v_max - v_ref
                             #   (voltage headroom). interrupt = the older CAN1_RX0 handler: i_q_filt*KT*GR
                             #   and the filtered bus voltage.
    reply_dlc: 7             # can.c can_tx_init(): DLC 7 (the old mbed firmware sent 6)
    i_max_A: 40.0            # main.c: I_MAX = 40 when unset (serial setup menu 'l')
    kt_NmPerA: 1.0           # main.c: KT = 1.0 when unset (menu 'k')
    firmware_gear_ratio: 1.0 # main.c: GR = 1.0 when unset (menu 'g'); T range = +-I_MAX*KT*GR = +-40 Nm
                             #   (can.c: unpack_cmd and pack_reply scale torque over it)
    ranges:
      p: [-12.5, 12.5]       # main.c: P_MIN/P_MAX = -12.5/12.5 when unset (menu 'p')
      v: [-65.0, 65.0]       # main.c: V_MIN/V_MAX = -65/65 when unset (menu 'v')
      kp: [0.0, 500.0]       # can.h KP_MIN 0; main.c KP_MAX = 500 when unset (menu 'x')
      kd: [0.0, 5.0]         # can.h KD_MIN 0; main.c KD_MAX = 5 when unset (menu 'd')
    vb_range_V: [0.0, 40.0]  # can.h VB_MIN 0, VB_MAX 40: byte 6 is float_to_uint(x, 0, 40, 8)
    watchdog: declared       # CAN_TIMEOUT is a flash setting, not readable over CAN: declare it here
    watchdog_s: 0.025        # main.c: CAN_TIMEOUT = 1000 cycles when unset; fsm.c counts it in MOTOR_MODE
                             #   at the 40 kHz loop (hw_config.h DT = 25 us): 1000 x 25 us; 0 = off
    set_zero: flash          # fsm.c: ZERO_CMD only in MENU_MODE (motor mode off), M_ZERO written to flash
  ak80-9:                # CubeMars AK80-9 in MIT mode
    protocol: cubemars
    firmware: cubemars
    reply_id: auto           # AK manual: replies to "0X00 + Drive ID"; others answer on the master id:
                             #   preflight detects which (and the length) per motor
    reply_dlc: 8             # AK manual lists 8 data fields (under "DLC: 6 bytes"): the bus budget counts 8
    temperature_offset_C: 0  # AK manual and TMotorCANControl: byte 6 is the temperature in degC as is
    ranges:                  # TMotorCANControl MIT_Params['AK80-9']
      p: [-12.5, 12.5]
      v: [-50.0, 50.0]
      kp: [0.0, 500.0]
      kd: [0.0, 5.0]
      t: [-18.0, 18.0]
    watchdog: none           # neither source documents a command timeout in MIT mode
    set_zero: none           # AK manual: FF..FE sets the current position to 0; it does not say if it persists
  ak10-9:                # CubeMars AK10-9 in MIT mode
    protocol: cubemars
    firmware: cubemars
    reply_id: auto
    reply_dlc: 8
    temperature_offset_C: 0
    ranges:                  # TMotorCANControl MIT_Params['AK10-9']
      p: [-12.5, 12.5]
      v: [-50.0, 50.0]
      kp: [0.0, 500.0]
      kd: [0.0, 5.0]
      t: [-65.0, 65.0]
    watchdog: none
    set_zero: none
  ak60-6:                # CubeMars AK60-6 in MIT mode
    protocol: cubemars
    firmware: cubemars
    reply_id: auto
    reply_dlc: 8
    temperature_offset_C: 0
    ranges:                  # TMotorCANControl MIT_Params['AK60-6']
      p: [-12.5, 12.5]
      v: [-50.0, 50.0]
      kp: [0.0, 500.0]
      kd: [0.0, 5.0]
      t: [-15.0, 15.0]
    watchdog: none
    set_zero: none
  dm-j4310:              # Damiao DM-J4310-2EC in MIT mode
    protocol: damiao
    firmware: damiao
    reply_dlc: 8
    ranges:                  # DM_CAN Limit_Param DM4310 [PMAX 12.5, VMAX 30, TMAX 10]; controlMIT kp 0..500, kd 0..5
      p: [-12.5, 12.5]
      v: [-30.0, 30.0]
      kp: [0.0, 500.0]
      kd: [0.0, 5.0]
      t: [-10.0, 10.0]
    watchdog: register       # register TIMEOUT (RID 9) in 50 us units, 0 = off: read at preflight
    set_zero: none
  dm-j8009:              # Damiao DM-J8009 in MIT mode
    protocol: damiao
    firmware: damiao
    reply_dlc: 8
    ranges:                  # DM_CAN Limit_Param DM8009 [PMAX 12.5, VMAX 45, TMAX 54]
      p: [-12.5, 12.5]
      v: [-45.0, 45.0]
      kp: [0.0, 500.0]
      kd: [0.0, 5.0]
      t: [-54.0, 54.0]
    watchdog: register
    set_zero: none

# Every motor gets these unless its entry overrides a key (ranges override per range, on top
# of the model's). `model` brings protocol, ranges and reply length; a motor or bus may name
# another model (or set `protocol:` for a motor without one).
motor_defaults:
  model: mini-cheetah    # the SCIT Dog's boards run bgkatz motorcontrol
  direction: 1           # +1: joint angle increases with the motor's reported angle
  zero_offset_rad: 0.0   # joint angle when the motor reports 0 (scitdog calibrate writes the overlay)
  gear_ratio: 1.0        # MIT motors report the OUTPUT shaft: 1. Rotor-units motors: the ratio
  torque_limit_Nm: 33.0  # joint torque clamp; robot.yaml motor.max_torque_Nm is 33 (Table 1)
  reply_effort: torque   # third reply field is torque (bgkatz i_q*KT*GR); "current" needs ranges.i
  ranges: {}             # overrides of the model's ranges (not T for bgkatz: computed)

# Joint order FL FR RL RR x span swing knee. Right-side swing/knee motors are mounted mirrored
# (their +rotation is about -y), hence direction -1. Verify every sign and zero with
# `scitdog preflight` (torque off: move each joint by hand in +q and check the reading).
# Note: a geared motor's output position at power-up is ambiguous by 2 pi / ratio; preflight
# refuses to start when a reading is outside the joint limits.
motors:
  - {joint: FL_span,  bus: FL, id: 1}
  - {joint: FL_swing, bus: FL, id: 2}
  - {joint: FL_knee,  bus: FL, id: 3}
  - {joint: FR_span,  bus: FR, id: 1}
  - {joint: FR_swing, bus: FR, id: 2, direction: -1}
  - {joint: FR_knee,  bus: FR, id: 3, direction: -1}
  - {joint: RL_span,  bus: RL, id: 1}
  - {joint: RL_swing, bus: RL, id: 2}
  - {joint: RL_knee,  bus: RL, id: 3}
  - {joint: RR_span,  bus: RR, id: 1}
  - {joint: RR_swing, bus: RR, id: 2, direction: -1}
  - {joint: RR_knee,  bus: RR, id: 3, direction: -1}

safety:
  max_missed_replies: 5        # consecutive cycles without a reply from one motor -> latched fault
  reply_window_s: 0.00085      # wait for replies until 0.85 ms after the cycle start; must hold
                               #   the bus budget (0.81 ms, see buses) with margin for the host
  watchdog_s: 0.025            # the longest firmware command watchdog allowed: a motor whose watchdog is
                               #   off or longer is not enabled (--allow-no-watchdog overrides, logged);
                               #   host detection (5 ms) is faster
  soft_start_s: 1.0            # controller torque x ramp 0 -> 1 over this after initialize()
  fault_mode: damping          # on a latched fault: damping (kd only) for fault_damping_s, then
  damping_kd: 1.0              #   zero torque, then exit motor mode ("zero": skip the damping)
  fault_damping_s: 1.0
  joint_limit_mode: zero       # torque pushing further past a joint limit -> 0 ("damping": -kd dq)
  position_fault_margin_rad: 0.15   # reading beyond the joint limits by more -> latched fault
  max_velocity_radps: 40.0     # |dq| reading above -> latched fault (V range is 65)
  max_position_jump_rad: 0.05  # reading jump > max_velocity x dt x cycles + this -> latched fault
  max_temperature_C: 80.0      # replies with a temperature (CubeMars, Damiao)
  max_current_A: 40.0          # |measured current| above (bgkatz: i_q from the torque field / (KT*GR)) -> fault
  min_bus_voltage_V: 0.0       # replies with a bus voltage (bgkatz interrupt variant): below -> fault (0: off)
  max_bus_voltage_V: 40.0      #   above -> fault (bgkatz V_BUS_MAX 40 V: the firmware zeroes its current there)
  min_voltage_headroom_V: 0.0  # bgkatz polled: v_max - v_ref below this in motor mode -> fault (voltage
                               #   saturation: the current loop cannot follow the command)
  send_timeout_s: 0.0005       # per frame (socketcan: wait for TX buffer space)
  shutdown_timeout_s: 0.5      # the stop sequence (zero torque, exit motor mode) ends within this
  stop_repeats: 2              # (zero torque, exit) rounds sent by the stop sequence
  bus_restart_s: 0.3           # bus-off: the other buses are stopped at once, then the off bus gets
                               #   this long to restart (kernel restart-ms 100 + margin) before its
                               #   motors get zero torque + exit; else they rely on their watchdog
  max_kp: 100.0                # joint PD mode limits (joint side)
  max_kd: 2.0

preflight:
  timeout_s: 0.05              # per query round
  attempts: 3
  margin_rad: 0.05             # plausible: inside the joint limits +- this
  max_velocity_radps: 0.5      # plausible: at rest
  scan_max_id: 32              # a motor missing? probe ids 1..32 on its bus (torque-off queries)
                               #   to report which unconfigured id answers instead (0: no scan)

timing:
  pace: true                   # apply_action waits for the next 1 ms slot (absolute deadlines)
  spin_s: 0.0002               # sleep to 0.2 ms before the deadline, then poll (time.sleep overshoots)
  late_tolerance_s: 0.0002     # a wake-up later than this counts as a late cycle
  stats_capacity: 600000       # cycles kept for p50/p99 (10 min at 1 kHz, 4.8 MB)
  overrun_max_consecutive: 10  # a late cycle = woke later than late_tolerance_s or worked longer than
  overrun_max_fraction: 0.05   #   the period; 10 in a row, or more than 5 % of overrun_window_s, latch a
  overrun_window_s: 1.0        #   fault (bounded stop). Paced runs only (real buses, boards in a thread)
  late_budget_fraction: 0.01   # a run with more late cycles than this is not "passed" (exit 1 with --strict)

link:                          # SocketCAN link checks at preflight (ip -details -statistics -json)
  error_warning: refuse        # controller ERROR-WARNING (TEC or REC >= 96): refuse | warn (ERROR-PASSIVE,
                               #   BUS-OFF, STOPPED always refuse)
  warn_error_counter: 0        # a TEC/REC above this (and below 96) is a warning
  error_history: warn          # bus errors / error-warning / -passive / bus-off since the link came up:
                               #   refuse | warn | ignore

operator:                      # the operator's stop (--deadman evdev:DEVICE or keyboard)
  heartbeat_timeout_s: 0.25    # no sign of life from the deadman's reader for this long -> stop (it
                               #   passes every 10 ms; a release is seen at once, not after this)
  arm_timeout_s: 20.0          # hold the deadman within this after preflight, or nothing is enabled
  button: BTN_TR               # the gamepad button held to run (linux/input-event-codes.h name)

imu:                           # the IMU (not on the motor buses); plugins: none, udp, mip
  plugin: none                 # none: simulated boards use the simulated robot's IMU, real motors have none
  options: {}                  # the plugin's: udp {host, port}; mip {device, baudrate}
  rate_hz: 500.0               # the rate it sends at (dropouts are gaps longer than 1.5 periods)
  max_age_s: 0.05              # newest sample older than this mid-run -> fault
  mounting_rpy_rad: [0.0, 0.0, 0.0]   # sensor frame -> body frame (roll, pitch, yaw); a MicroStrain
                               #   mounted upright (x forward, z down) is [3.14159265, 0, 0]

calibration:                   # scitdog calibrate
  jig_q_rad: [0.0, 0.0, -1.5707963267948966]  # the jig pose per leg (span, swing, knee): hip level,
                               #   thigh vertical, shank horizontal (a 90 degree knee block); README
  overlay: can.calibration.yaml  # written beside this file; merged over the motors' zero_offset_rad
  samples: 20                  # readings averaged per motor
  max_spread_rad: 0.005        # the readings of one motor must agree this closely (at rest in the jig)
  verify_tolerance_rad: 0.002  # the second read must give the jig pose within this
