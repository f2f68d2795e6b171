"""The motors' telemetry per control cycle: what each reply says beyond position and velocity,
as its firmware means it, laid out for the log's ``/motors`` channel.

One preallocated vector (:attr:`MotorTelemetry.vector`, joint order, 12 values per field) that
the backend updates in place each cycle and the recorder copies in one go:

=================  =====  =============================================================
field              unit   meaning
=================  =====  =============================================================
temperature        degC   the hottest temperature the reply reports (NaN: none in this layout)
current            A      measured current (bgkatz: the torque field / (KT x GR), the
                          firmware's i_q; others: torque / the robot's K_I)
torque             Nm     the torque field, joint space (bgkatz polled: the largest i_q x KT x
                          GR since the previous command, see ``peak``)
peak               0/1    1 where ``torque``/``current`` are that running maximum (polled)
error_code         1      the reply's error code / Damiao state >= 8 (0: none)
bus_voltage        V      bus voltage (bgkatz interrupt variant; NaN otherwise)
voltage_headroom   V      v_max - v_ref of the current loop (bgkatz polled; NaN otherwise)
reply_age          s      time since the motor's last reply, at the end of the cycle
=================  =====  =============================================================
"""
from __future__ import annotations

import numpy as np

from ... import N_JOINTS

__all__ = ["MotorTelemetry", "TELEMETRY_FIELDS"]

#: (field, unit) of the ``/motors`` channel, each with one value per joint
TELEMETRY_FIELDS = (("temperature", "degC"), ("current", "A"), ("torque", "Nm"), ("peak", "1 (0/1)"),
                    ("error_code", "1 (code)"), ("bus_voltage", "V"), ("voltage_headroom", "V"),
                    ("reply_age", "s"))


class MotorTelemetry:
    """The ``/motors`` vector and views into it, one ``(12,)`` array per field."""

    def __init__(self) -> None:
        n = N_JOINTS
        self.vector = np.full(n * len(TELEMETRY_FIELDS), np.nan)
        self.fields = {name: self.vector[i * n:(i + 1) * n] for i, (name, _) in enumerate(TELEMETRY_FIELDS)}
        self.fields["error_code"][:] = 0.0
        self.fields["peak"][:] = 0.0
        self.fields["reply_age"][:] = np.inf

    @property
    def field_specs(self) -> tuple[tuple[str, int, str], ...]:
        """``(name, count, unit)`` of every field, in vector order."""
        return tuple((name, N_JOINTS, unit) for name, unit in TELEMETRY_FIELDS)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.fields[name]
