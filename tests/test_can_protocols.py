"""Protocol plugins: MIT replies of 6/7/8 bytes, CubeMars AK and Damiao layouts, pinned to byte
vectors computed by hand from the firmware / vendor formulas (arithmetic in the comments), then
decoded end to end by the backend against simulated boards speaking each layout."""
from __future__ import annotations

from pathlib import Path
import copy

import numpy as np
import pytest
import yaml

from helpers import CONFIGS, robot_ns
from scitdog_cli.backends.can import mit
from scitdog_cli.backends.can.backend import CanBackend
from scitdog_cli.backends.can.config import can_config_from_dict
from scitdog_cli.backends.can.protocol import get_protocol, protocol_names
from scitdog_cli.backends.can.vendors import pack_cubemars_reply, pack_damiao_reply
from scitdog_cli.errors import ConfigError

ROBOT = robot_ns()
CAN_YAML = CONFIGS / "can.yaml"


def _dict(**motor_defaults):
    d = yaml.safe_load(Path(CAN_YAML).read_text())
    d["motor_defaults"].update(motor_defaults)
    d["safety"].update({"soft_start_s": 0.0, "fault_damping_s": 0.0, "max_velocity_radps": 25.0})
    d["timing"]["pace"] = False
    return d


def _motor(d, proto="mit", **ranges):
    d = copy.deepcopy(d)
    d["motor_defaults"]["protocol"] = proto
    d["motor_defaults"]["ranges"].update(ranges)
    cfg = can_config_from_dict(d)
    return cfg.motors[0], get_protocol(proto)(cfg.motors[0], cfg.master_id)


def test_builtin_protocols_registered():
    assert {"mit", "cubemars", "damiao"} <= set(protocol_names())


# ------------------------------------------------------------------------------- MIT 7 bytes
def test_mit_seven_byte_reply_bus_voltage_by_hand():
    # can.yaml ranges: P +-12.5, V +-65, T +-36. p = v = t = 0:
    #   p: int(12.5 * 65535 / 25) = int(32767.5) = 32767 = 0x7FFF
    #   v: int(65 * 4095 / 130)   = int(2047.5)  = 2047  = 0x7FF
    #   t: int(36 * 4095 / 72)    = int(2047.5)  = 2047  = 0x7FF
    # bus voltage 24.3 V on bgkatz's VB range 0..40 V, 8 bits:
    #   int(24.3 * 255 / 40) = int(154.9125) = 154 = 0x9A -> decodes to 154 * 40 / 255 = 24.156862... V
    m, p = _motor(_dict(reply_dlc=7))
    r = mit.MitRanges.from_mapping(m.ranges)
    frame = mit.pack_reply(1, 0.0, 0.0, 0.0, r, bus_voltage=24.3)
    assert frame == bytes.fromhex("017FFF7FF7FF9A")
    rep = p.decode_reply(frame)
    assert rep.bus_voltage_V == pytest.approx(154 * 40 / 255, abs=1e-12)
    assert rep.temperature_C is None and rep.error is None and rep.key == 1
    assert mit.unpack_reply(frame, r).bus_voltage_V == pytest.approx(154 * 40 / 255, abs=1e-12)
    assert p.reply_key(0, frame, 0) == 1                       # routed like 6/8-byte replies
    assert p.reply_key(0, frame[:5], 0) is None
    with pytest.raises(ValueError, match="6 or 7 or 8"):
        p.decode_reply(frame[:5])


def test_mit_reply_lengths_and_budget_declaration():
    d = _dict()
    for n in (6, 7, 8):
        m, p = _motor({**d, "motor_defaults": {**d["motor_defaults"], "reply_dlc": n}})
        assert type(p).reply_dlc(m) == n
    d["motor_defaults"]["reply_dlc"] = 5
    with pytest.raises(ConfigError, match="reply_dlc.*6, 7, 8"):
        can_config_from_dict(d)


# ------------------------------------------------------------------------------- CubeMars AK
def test_cubemars_reply_by_hand():
    # AK80-9-like ranges P +-12.5 rad, V +-50 rad/s, T +-18 Nm (torque limit 15 Nm < 18):
    #   p =  1.0: int(13.5 * 65535 / 25) = int(35388.9) = 35388 = 0x8A3C
    #   v = -2.0: int(48 * 4095 / 100)   = int(1965.6)  = 1965  = 0x7AD
    #   t =  3.0: int(21 * 4095 / 36)    = int(2388.75) = 2388  = 0x954
    #   byte3 = 0x7A, byte4 = 0xD << 4 | 0x9 = 0xD9, byte5 = 0x54
    #   temperature 45 C -> 45 + 40 = 85 = 0x55; error 2 (over-current)
    d = _dict(torque_limit_Nm=15.0)
    m, p = _motor(d, "cubemars", v=[-50.0, 50.0], t=[-18.0, 18.0])
    r = mit.MitRanges.from_mapping(m.ranges)
    frame = pack_cubemars_reply(2, 1.0, -2.0, 3.0, r, 45.0, 2)
    assert frame == bytes.fromhex("028A3C7AD9545502")
    rep = p.decode_reply(frame)
    assert rep.key == 2 and rep.temperature_C == 45.0 and rep.error == 2
    assert rep.position == pytest.approx(35388 * 25 / 65535 - 12.5, abs=1e-12)
    assert rep.velocity == pytest.approx(1965 * 100 / 4095 - 50, abs=1e-12)
    assert rep.effort == pytest.approx(2388 * 36 / 4095 - 18, abs=1e-12)
    assert "over-current" in p.describe_error(2)
    with pytest.raises(ValueError, match="8 bytes"):          # AK firmware always sends 8
        p.decode_reply(frame[:6])
    assert p.reply_key(0, frame[:6], 0) is None


# ------------------------------------------------------------------------------- Damiao
def test_damiao_reply_by_hand():
    # DM-J4310 default ranges P +-12.5 rad, V +-30 rad/s, T +-10 Nm; motor id 3, state 1 (enabled):
    #   byte0 = state << 4 | id & 0xF = 0x13
    #   p = -0.5: int(12.0 * 65535 / 25) = int(31456.8) = 31456 = 0x7AE0
    #   v =  1.5: int(31.5 * 4095 / 60)  = int(2149.875) = 2149 = 0x865
    #   t = -2.0: int(8 * 4095 / 20)     = 1638 (exact)         = 0x666
    #   byte3 = 0x86, byte4 = 0x5 << 4 | 0x6 = 0x56, byte5 = 0x66
    #   T_MOS 40 C = 0x28, T_Rotor 52 C = 0x34 (no offset)
    d = _dict(torque_limit_Nm=8.0)
    m, p = _motor(d, "damiao", v=[-30.0, 30.0], t=[-10.0, 10.0])
    r = mit.MitRanges.from_mapping(m.ranges)
    frame = pack_damiao_reply(3, 1, -0.5, 1.5, -2.0, r, 40, 52)
    assert frame == bytes.fromhex("137AE086566628" + "34")
    assert p.reply_key(0, frame, 0) == 3
    m3 = can_config_from_dict(d | {"motor_defaults": {**d["motor_defaults"], "protocol": "damiao",
                                                      "ranges": {**d["motor_defaults"]["ranges"],
                                                                 "v": [-30.0, 30.0], "t": [-10.0, 10.0]}}}).motors[2]
    p3 = get_protocol("damiao")(m3, 0)
    assert m3.can_id == 3 and p3.key == 3
    rep = p3.decode_reply(frame)
    assert rep.key == 3 and rep.error == 0                   # "enabled" is not an error
    assert rep.temperature_C == 52.0 and rep.temperatures_C == (40.0, 52.0)
    assert rep.position == pytest.approx(31456 * 25 / 65535 - 12.5, abs=1e-12)
    assert rep.velocity == pytest.approx(2149 * 60 / 4095 - 30, abs=1e-12)
    assert rep.effort == pytest.approx(1638 * 20 / 4095 - 10, abs=1e-12)
    # state 0xB (MOS over-temperature) in the high nibble: byte0 = 0xB3
    bad = pack_damiao_reply(3, 0xB, -0.5, 1.5, -2.0, r, 90, 52)
    assert bad[0] == 0xB3
    rb = p3.decode_reply(bad)
    assert rb.error == 0xB and "MOS over-temperature" in p3.describe_error(rb.error)
    # the MIT plugin would misread this frame as motor id 0x13 = 19: the nibble matters
    assert get_protocol("mit").reply_key(0, frame, 0) == 0x13


def test_damiao_ids_must_differ_in_low_nibble():
    d = _dict()
    d["motor_defaults"]["protocol"] = "damiao"
    d["motors"][2]["id"] = 0x11                                # FL knee 0x11 vs FL span 1: both key 1
    with pytest.raises(ConfigError, match="both reply with key 1"):
        can_config_from_dict(d)


def test_protocol_per_bus_and_motor_precedence():
    d = _dict()
    d["buses"][1]["protocol"] = "cubemars"
    d["motors"][5]["protocol"] = "mit"                         # FR_knee keeps mit explicitly
    cfg = can_config_from_dict(d)
    by = {m.joint: m.protocol for m in cfg.motors}
    assert by["FR_span"] == by["FR_swing"] == "cubemars" and by["FR_knee"] == "mit"
    assert by["FL_span"] == "mit" and by["RR_knee"] == "mit"
    d["buses"][0]["protocol"] = "nope"
    with pytest.raises(ConfigError, match="registered motor protocol"):
        can_config_from_dict(d)


# ------------------------------------------------------------------------------- end to end
@pytest.mark.parametrize("proto, sim, check", [
    ("mit", {"reply_dlc": 7, "bus_voltage_V": 24.0}, "vbus"),
    ("damiao", {}, "two_temps"),
    ("cubemars", {}, "temp"),
])
def test_backend_decodes_each_layout_end_to_end(proto, sim, check):
    d = _dict()
    d["motor_defaults"]["protocol"] = proto
    d["motor_defaults"]["reply_dlc"] = 8 if proto != "mit" else 7
    cfg = can_config_from_dict(d)
    b = CanBackend(ROBOT, cfg, simulate_motors=True, sim_options={"actuator": "ideal", **sim})
    try:
        rep = b.preflight()
        assert rep["ok"], rep["problems"]
        stand = np.tile(np.asarray(ROBOT.leg.stand_q_rad, float), 4)
        for j, mrep in rep["motors"].items():
            assert mrep["answered"] and mrep["replies"] == 1
        q = np.array([rep["motors"][j]["position_rad"] for j in rep["motors"]])
        np.testing.assert_allclose(q, stand, atol=25 / 65535 + 1e-9)   # one position LSB
        if check == "vbus":
            # int(24 * 255 / 40) = int(153.0) = 153 -> 153 * 40 / 255 = 24.0 V
            assert all(m["bus_voltage_V"] == pytest.approx(24.0, abs=1e-12) for m in rep["motors"].values())
            assert all(m["temperature_C"] is None for m in rep["motors"].values())
        elif check == "two_temps":
            # node: T_MOS = 35 C, T_Rotor = 40 C; the hotter one is the motor's temperature
            assert all(m["temperature_C"] == 40.0 and m["error"] == 0 for m in rep["motors"].values())
        else:
            assert all(m["temperature_C"] == 35.0 for m in rep["motors"].values())
        obs = b.initialize()
        assert not obs.fault
        from scitdog_cli.backends.base import Action
        for _ in range(5):
            b.apply_action(Action(tau_ref_Nm=np.zeros(12)))
        st = b.stats()
        assert st["missed_replies_total"] == 0 and st["decode_errors"] == 0 and st["unexpected_frames"] == 0
    finally:
        b.shutdown()


def test_damiao_motor_fault_state_latches():
    d = _dict()
    d["motor_defaults"]["protocol"] = "damiao"
    cfg = can_config_from_dict(d)
    b = CanBackend(ROBOT, cfg, simulate_motors=True, sim_options={"actuator": "ideal"})
    try:
        b.initialize()
        from scitdog_cli.backends.base import Action
        b.node.error_code[4] = 0xA                             # FR_swing reports over-current
        b.apply_action(Action(tau_ref_Nm=np.zeros(12)))
        assert b.fault is not None and "FR_swing" in b.fault and "over-current" in b.fault
    finally:
        b.shutdown()
