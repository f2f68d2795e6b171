"""What a simulated motor board's firmware does, per firmware variant (:class:`BoardFirmware`).

The simulated boards (:mod:`.node`) are no kinder than the firmware they stand for. For
bgkatz motorcontrol every behaviour below is read from its source (github.com/bgkatz/
motorcontrol at 3586419; the file that says it is named); CubeMars and Damiao firmware is
closed, so where their manuals say nothing the board takes the strict (worst) case.

``commands_in_menu``   a command received outside motor mode is stored (bgkatz: ``can_tx_rx``
                       calls ``unpack_cmd`` in every state) and acts once motor mode is
                       entered, because ``keep_on_enter``: entering motor mode keeps the last
                       command (``fsm_enter_state`` calls ``reset_foc``, which does not zero the
                       commands; only leaving motor mode does, ``zero_commands``)
``watchdog_s``         the command watchdog (None: none). It counts only in motor mode and only
                       a command resets it (bgkatz ``fsm.c``: ``controller.timeout++`` in
                       MOTOR_MODE, reset in the CAN handler's command branch, not by the special
                       frames); when it expires the commands are zeroed (bgkatz) or the motor
                       disables itself with state 0xD, "communication lost" (Damiao)
``set_zero``           ``menu``: set-zero only outside motor mode, written to flash (bgkatz
                       ``update_fsm``: ZERO_CMD in MENU_MODE); ``any``; ``none``: ignored
``reply_first``        the reply is packed before the frame is processed (bgkatz: the state
                       before a command; polled replies reset ``i_mag_max`` after answering)
``reply_variant``      bgkatz ``interrupt`` / ``polled`` (:mod:`.models`)
``reply_id``           CubeMars: ``master`` or ``motor`` (the "0X00 + Drive ID" of the manual)
``reply_dlc``          the reply length the board sends
``damiao_*``           Damiao registers: control mode (1 MIT), TIMEOUT (50 us units), MST_ID;
                       ``damiao_enable_ignored`` stands for firmware that does not enable on
                       ``FF..FC`` to the MIT id (older firmware wants a mode-dependent id)

``legacy`` is the kinder board this project had before (command zeroed on enable, any frame
feeds the watchdog, set-zero in any mode): for tests that show the difference only.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from .models import BGKATZ_LOOP_DT_S

__all__ = ["BoardFirmware", "board_firmware"]


@dataclass(frozen=True)
class BoardFirmware:
    kind: str = "generic"
    commands_in_menu: bool = True
    keep_on_enter: bool = True
    watchdog_s: float | None = 0.025
    watchdog_any_frame: bool = False
    set_zero: str = "menu"
    reply_first: bool = False
    reply_variant: str | None = None
    reply_id: str = "master"
    reply_dlc: int = 8
    temperature_offset_C: float = 0.0
    damiao_control_mode: int = 1
    damiao_timeout: int = 400              # x 50 us = 20 ms
    damiao_mst_id: int | None = None       # None: the map's master_id
    damiao_enable_ignored: bool = False


def board_firmware(motor, master_id: int, overrides: Mapping[str, Any] | None = None) -> BoardFirmware:
    """The board firmware of ``motor`` (a MotorConfig) from its model, with ``overrides``
    (any :class:`BoardFirmware` field; ``legacy=True`` for the old kinder board)."""
    o = dict(overrides or {})
    legacy = bool(o.pop("legacy", False))
    mo = motor.model
    fw = mo.firmware if mo is not None else "generic"
    dlc = motor.reply_dlc if motor.reply_dlc is not None else (8 if motor.protocol != "mit" else 6)
    if fw == "bgkatz":
        wd = mo.watchdog_s if mo.watchdog_s is not None else 1000 * BGKATZ_LOOP_DT_S
        base = BoardFirmware(kind="bgkatz", watchdog_s=wd if wd > 0 else None, set_zero="menu", reply_first=True,
                             reply_variant=mo.reply_variant, reply_dlc=dlc)
    elif motor.protocol == "cubemars":
        rid = mo.reply_id if mo is not None else "master"
        base = BoardFirmware(kind="cubemars", watchdog_s=None, set_zero="menu", reply_dlc=dlc,
                             reply_id="motor" if rid == "auto" else rid,
                             temperature_offset_C=mo.temperature_offset_C if mo is not None else 0.0)
    elif motor.protocol == "damiao":
        base = BoardFirmware(kind="damiao", watchdog_s=None, set_zero="menu", reply_dlc=8)
    else:
        base = BoardFirmware(kind="generic", reply_dlc=dlc)
    if legacy:
        base = dataclasses.replace(base, commands_in_menu=False, keep_on_enter=False, watchdog_any_frame=True,
                                   set_zero="any", reply_first=False)
    unknown = set(o) - {f.name for f in dataclasses.fields(BoardFirmware)}
    if unknown:
        raise ValueError(f"unknown board firmware settings {sorted(unknown)}")
    fw_out = dataclasses.replace(base, **o)
    if fw_out.kind == "damiao":
        t = fw_out.damiao_timeout
        fw_out = dataclasses.replace(fw_out, watchdog_s=t * 50e-6 if t > 0 else None)
    if fw_out.damiao_mst_id is None:
        fw_out = dataclasses.replace(fw_out, damiao_mst_id=int(master_id))
    return fw_out
