"""Building the CAN backend from the command line's options (real buses or simulated boards)."""
from __future__ import annotations

import copy
from pathlib import Path

from ..config.schema import read_yaml
from ..errors import ScitdogError


def _bus_assignments(values, option: str, names: list[str], allow_all: bool) -> dict[str | None, str]:
    """``['FL=can4', 'x']`` -> ``{'FL': 'can4', None: 'x'}`` (None: every bus); one-line errors."""
    out: dict[str | None, str] = {}
    for v in values or ():
        if "=" in v:
            bus, _, val = v.partition("=")
            bus, val = bus.strip(), val.strip()
            if bus not in names:
                raise ScitdogError(f"{option} {v}: expected BUS=VALUE with BUS one of {', '.join(names)}")
        elif allow_all:
            bus, val = None, v.strip()
        else:
            raise ScitdogError(f"{option} {v}: expected BUS=VALUE (e.g. {names[0] if names else 'FL'}=can4)")
        if not val:
            raise ScitdogError(f"{option} {v}: expected a non-empty value")
        out[bus] = val
    return out


def can_config_for(path: str | Path | None, project_root: Path, interface: str | None = None,
                   channels=(), protocols=()):
    """Load and validate the CAN map with the command line's overrides.

    ``interface`` replaces every bus's python-can interface and nothing else (``virtual``
    keeps each bus's configured channel: buses on different channels stay apart);
    ``channels`` (``['FL=can4', ...]``) move single buses; ``protocols`` (``['damiao']`` for
    every bus or ``['FL=cubemars']``) set the protocol of every motor on the bus(es).
    """
    from ..backends.can.config import can_config_from_dict

    p = Path(path) if path else project_root / "configs" / "can.yaml"
    data = copy.deepcopy(read_yaml(p))
    buses = [b for b in data.get("buses", []) if isinstance(b, dict)] if isinstance(data, dict) else []
    names = [str(b.get("name")) for b in buses]
    chan = _bus_assignments(channels, "--can-channel", names, allow_all=False)
    proto = _bus_assignments(protocols, "--protocol", names, allow_all=True)
    for b in buses:
        if interface:
            b["interface"] = interface
        if b.get("name") in chan:
            b["channel"] = chan[b["name"]]
        pr = proto.get(b.get("name"), proto.get(None))
        if pr is not None:
            b["protocol"] = pr
            for m in data.get("motors", []) or []:
                if isinstance(m, dict) and m.get("bus") == b.get("name"):
                    m["protocol"] = pr
    return can_config_from_dict(data, str(p))


def make_can_backend(project, *, can_config=None, interface=None, simulate_motors=False, plant="mujoco",
                     setup=None, seed=0, logger=None, fault=None, channels=(), protocols=(), realtime=False):
    """The CAN backend for a run. ``simulate_motors``: False (real motors), True/'step_on_receive'
    (deterministic simulated boards) or 'thread'; ``plant``: 'mujoco' (the whole simulated robot
    behind the boards, with the experiment's ``setup``) or 'paper' (per-joint motor-leg models)."""
    from ..backends.can import create_can_backend
    from ..backends.can.mujoco_plant import mujoco_actuator_factory

    cfg = can_config_for(can_config, project.root, interface, channels, protocols)
    sim_options = None
    if simulate_motors:
        if plant == "mujoco":
            sim_options = {"actuator": mujoco_actuator_factory(setup=setup, seed=seed), "seed": seed}
        elif plant == "paper":
            sim_options = {"actuator": "paper", "seed": seed}
        else:
            raise ScitdogError(f"--motor-plant {plant!r}: expected 'mujoco' or 'paper'")
    return create_can_backend(project.robot, cfg, simulate_motors=simulate_motors, logger=logger,
                              sim_options=sim_options, fault=fault, realtime=bool(realtime))


def open_can_log(path, *, flush_every_s: float = 0.25, fsync_every_s: float | None = 1.0, queue_s: float = 2.0):
    """The log of a CAN run: an MCAP written by a background thread fed by a bounded queue
    (:class:`~scitdog_cli.logs.async_writer.AsyncRunLogWriter`), so the control loop never
    waits for the disk; full queues drop log rows (with an event), never control cycles."""
    from ..logs.async_writer import AsyncRunLogWriter
    from ..logs.writer import compression_options

    return AsyncRunLogWriter.open(path, flush_every_s=flush_every_s or 0.25, fsync_every_s=fsync_every_s,
                                  time_base="host", queue_s=queue_s, **compression_options())


def plant_sim(backend):
    """The SimBackend behind simulated boards (for ground truth, press plate...), else None."""
    node = getattr(backend, "node", None)
    act = getattr(node, "actuator", None) if node is not None else None
    return getattr(act, "sim", None)
