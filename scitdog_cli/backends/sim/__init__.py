"""MuJoCo simulation backend (registered as ``'sim'``): MJCF generated from the robot config."""
from .backend import INNER_FIELDS, SimBackend, raw_mj_step_rate
from .mjcf import SimSetup, build_mjcf, build_model, joint_load_inertia, model_index, stand_qpos

__all__ = ["SimBackend", "SimSetup", "INNER_FIELDS", "build_mjcf", "build_model", "stand_qpos",
           "joint_load_inertia", "model_index", "raw_mj_step_rate"]
