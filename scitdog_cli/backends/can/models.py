"""Firmware facts of one motor type, as data: the presets of can.yaml's ``models:`` section.

A :class:`FirmwareModel` says what a motor's firmware does with the MIT-family frames beyond
the layout the protocol plugin decodes: which ranges it scales by, what its reply's fields
mean, how its command watchdog is set (and whether the host can read it), what its set-zero
frame does. Every value comes from configs/can.yaml, where each has its source; this module
only gives the values their meaning (and the tables that are code, not settings: error names).

Firmware and what the facts mean:

``bgkatz`` (github.com/bgkatz/motorcontrol)
    T range ``+-i_max_A * kt_NmPerA * firmware_gear_ratio`` for commands and replies
    (computed, never written). Replies (7 bytes, to the master id) come in two variants:
    ``interrupt`` (the CAN receive interrupt of older firmware): byte 6 = the filtered bus
    voltage, torque field = ``i_q_filt * KT * GR``; ``polled`` (the current firmware reads CAN in
    its 40 kHz loop): byte 6 = ``v_max - v_ref``, the voltage headroom of the current loop (0 in
    menu mode until motor mode ran once: not a bus voltage), torque field = ``i_mag_max * KT *
    GR`` where ``i_mag_max`` is the largest ``i_q`` (signed) since the previous command (reset
    to the present ``i_q`` by each command). Commands are unpacked in every mode and kept on
    entering motor mode; the watchdog (flash ``CAN_TIMEOUT`` x 25 us, 0 = off) counts only in
    motor mode and is reset only by commands; set-zero works only in menu mode and writes
    flash. None of the settings can be read over CAN: they are declared in can.yaml.
``cubemars`` (AK series, MIT mode)
    Replies of 6 or 8 bytes, to the master id or to the motor's own id (``reply_id: auto``:
    preflight detects which per motor); byte 6 the temperature ``+ temperature_offset_C``,
    byte 7 an error code (:data:`CUBEMARS_MIT_ERRORS`). No documented command watchdog.
``damiao`` (DM series, MIT mode)
    Registers (control mode, TIMEOUT, PMAX/VMAX/TMAX, MST_ID, ESC_ID) read at preflight
    (:mod:`.damiao_registers`); the state nibble of every reply must say "enabled" once motor
    mode was entered.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["FirmwareModel", "CUBEMARS_MIT_ERRORS", "BGKATZ_LOOP_DT_S", "model_from_tree"]

#: bgkatz motorcontrol's control loop period (``hw_config.h`` ``DT``): the unit of CAN_TIMEOUT
BGKATZ_LOOP_DT_S = 25e-6

#: Error byte of CubeMars AK replies in MIT mode (TMotorCANControl ``mit_can.py`` ERROR_CODES).
#: The AK manual's servo-mode list (6 = MOSFET over-temperature, 7 = stall) is another mode's.
CUBEMARS_MIT_ERRORS = {0: "no fault", 1: "over-temperature", 2: "over-current", 3: "over-voltage",
                       4: "under-voltage", 5: "encoder fault",
                       6: "phase current unbalance (the hardware may be damaged)"}


@dataclass(frozen=True)
class FirmwareModel:
    """One preset of ``models:`` (see the module docstring for what each field means)."""

    name: str
    protocol: str
    firmware: str = "generic"
    reply_dlc: int | None = None
    reply_variant: str | None = None
    reply_id: str = "master"
    temperature_offset_C: float = 0.0
    i_max_A: float | None = None
    kt_NmPerA: float | None = None
    firmware_gear_ratio: float | None = None
    vb_range_V: tuple[float, float] | None = None
    watchdog: str = "none"
    watchdog_s: float | None = None
    set_zero: str = "none"

    @property
    def torque_per_amp(self) -> float | None:
        """``KT * GR`` (bgkatz): output torque per amp of ``i_q``; None if not known."""
        if self.kt_NmPerA is None or self.firmware_gear_ratio is None:
            return None
        return self.kt_NmPerA * self.firmware_gear_ratio

    @property
    def t_max_Nm(self) -> float | None:
        """bgkatz: ``I_MAX * KT * GR`` (the T range's upper end); None otherwise."""
        k = self.torque_per_amp
        return None if k is None or self.i_max_A is None or self.firmware != "bgkatz" else self.i_max_A * k

    @property
    def effort_meaning(self) -> str:
        """What the reply's torque field holds: ``torque`` (the motor's torque), or
        ``peak_torque`` (bgkatz polled: the largest ``i_q x KT x GR`` since the last command)."""
        return "peak_torque" if self.firmware == "bgkatz" and self.reply_variant == "polled" else "torque"

    @property
    def byte6_meaning(self) -> str | None:
        """bgkatz 7-byte replies: ``bus_voltage`` (interrupt) or ``voltage_headroom`` (polled)."""
        if self.firmware != "bgkatz":
            return None
        return "voltage_headroom" if self.reply_variant == "polled" else "bus_voltage"

    def watchdog_declared_s(self) -> float | None:
        """The declared watchdog (``watchdog: declared``), None when it is read or unknown."""
        return self.watchdog_s if self.watchdog == "declared" else None


def model_from_tree(name: str, tree: Any) -> FirmwareModel:
    """A :class:`FirmwareModel` from a validated ``models:`` entry (config layer)."""
    vb = tree.vb_range_V
    return FirmwareModel(name=name, protocol=tree.protocol, firmware=tree.firmware, reply_dlc=tree.reply_dlc,
                         reply_variant=tree.reply_variant, reply_id=tree.reply_id,
                         temperature_offset_C=float(tree.temperature_offset_C), i_max_A=tree.i_max_A,
                         kt_NmPerA=tree.kt_NmPerA, firmware_gear_ratio=tree.firmware_gear_ratio,
                         vb_range_V=None if vb is None else (float(vb[0]), float(vb[1])),
                         watchdog=tree.watchdog, watchdog_s=tree.watchdog_s, set_zero=tree.set_zero)


def models_from_tree(models: Mapping[str, Any]) -> dict[str, FirmwareModel]:
    return {k: model_from_tree(k, v) for k, v in models.items()}
