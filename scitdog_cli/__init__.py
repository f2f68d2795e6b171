"""scitdog: experiment runner for compliant leg control of the SCIT Dog quadruped."""

__version__ = "0.1.0"

LEGS = ("FL", "FR", "RL", "RR")
JOINTS = ("span", "swing", "knee")
JOINT_NAMES = tuple(f"{leg}_{j}" for leg in LEGS for j in JOINTS)
N_LEGS = 4
N_JOINTS = 12
