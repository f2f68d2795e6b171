"""Building the CAN backend from the command line's options (real buses or simulated boards)."""
from __future__ import annotations

import copy
from pathlib import Path

from ..config.schema import read_yaml
from ..errors import ScitdogError


def can_config_for(path: str | Path | None, project_root: Path, interface: str | None = None):
    """Load and validate the CAN map; ``interface`` overrides every bus's python-can interface
    (e.g. ``virtual``), giving each bus its own channel name."""
    from ..backends.can.config import can_config_from_dict

    p = Path(path) if path else project_root / "configs" / "can.yaml"
    data = copy.deepcopy(read_yaml(p))
    if interface:
        for b in data.get("buses", []):
            if isinstance(b, dict):
                b["interface"] = interface
                b["channel"] = f"scitdog-{b.get('name', 'bus')}"
    return can_config_from_dict(data, str(p))


def make_can_backend(project, *, can_config=None, interface=None, simulate_motors=False, plant="mujoco",
                     setup=None, seed=0, logger=None, fault=None):
    """The CAN backend for a run. ``simulate_motors``: False (real motors), True/'step_on_receive'
    (deterministic simulated boards) or 'thread'; ``plant``: 'mujoco' (the whole simulated robot
    behind the boards, with the experiment's ``setup``) or 'paper' (per-joint motor-leg models)."""
    from ..backends.can import create_can_backend
    from ..backends.can.mujoco_plant import mujoco_actuator_factory

    cfg = can_config_for(can_config, project.root, interface)
    sim_options = None
    if simulate_motors:
        if plant == "mujoco":
            sim_options = {"actuator": mujoco_actuator_factory(setup=setup, seed=seed), "seed": seed}
        elif plant == "paper":
            sim_options = {"actuator": "paper", "seed": seed}
        else:
            raise ScitdogError(f"--motor-plant {plant!r}: expected 'mujoco' or 'paper'")
    return create_can_backend(project.robot, cfg, simulate_motors=simulate_motors, logger=logger,
                              sim_options=sim_options, fault=fault)


def plant_sim(backend):
    """The SimBackend behind simulated boards (for ground truth, press plate...), else None."""
    node = getattr(backend, "node", None)
    act = getattr(node, "actuator", None) if node is not None else None
    return getattr(act, "sim", None)
