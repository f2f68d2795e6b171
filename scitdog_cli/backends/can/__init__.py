"""CAN hardware backend: MIT-protocol codec, bus set, simulated motor node, fault injection.

Construct from the configs::

    from scitdog_cli.backends.can import create_can_backend
    backend = create_can_backend(robot, "configs/can.yaml", logger=frame_logger)

or by name, ``make_backend('can', robot=robot, can_config=path)`` (importing this package
registers ``'can'``). ``simulate_motors=True`` runs the same stack against simulated MIT motor
boards on python-can ``virtual`` buses (no hardware).
"""
from .backend import STATS_KEYS, CanBackend, create_can_backend, sigterm_as_keyboard_interrupt
from .config import CanConfig, can_config_from_dict, load_can_config
from .faults import FaultInjectingBus
from .node import SimulatedMotorNode, StepOnReceiveBus
from .protocol import MotorProtocol, get_protocol, protocol_names, register_protocol
from .timing import DeadlinePacer, realtime_gc

__all__ = [
    "CanBackend", "create_can_backend", "sigterm_as_keyboard_interrupt", "STATS_KEYS",
    "CanConfig", "load_can_config", "can_config_from_dict", "FaultInjectingBus",
    "SimulatedMotorNode", "StepOnReceiveBus", "MotorProtocol", "get_protocol", "protocol_names",
    "register_protocol", "DeadlinePacer", "realtime_gc",
]
