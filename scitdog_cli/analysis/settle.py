"""The settle test of the standing protocols (impact, gaits): one compiled kernel, used tick by
tick by :class:`SettleDetector` and, inside a compiled run segment, by
:mod:`scitdog_cli.engine.segment` (issue 25), so the rule exists once.

Settled at tick k when, over the last ``n`` ticks (``window_s = n dt``), the mean COM speed
``|com_k - com_{k-n}| / window_s`` is below ``com_speed_mps``, every joint speed stayed below
``joint_speed_radps``, and ``t >= min_time_s``. ``com`` may be any position-like vector (the
true COM in simulation, the kinematic height estimate on hardware).
"""
from __future__ import annotations

import math

import numpy as np

from ..model.kernel_cache import njit

__all__ = ["SettleDetector", "settle_update", "S_K", "S_SPEED", "S_JOINT", "S_N", "S_WINDOW", "S_TMIN",
           "S_VMAX", "S_WMAX", "S_SIZE"]

# the detector's state/parameter vector (float64): tick count, the last window's speeds, the parameters
S_K, S_SPEED, S_JOINT, S_N, S_WINDOW, S_TMIN, S_VMAX, S_WMAX = range(8)
S_SIZE = 8


@njit
def settle_update(S, com_ring, wmax_ring, t_s, com, joint_speed):
    """Feed one tick (the COM-like vector ``com`` and the joint speeds) into the ring buffers
    ``com_ring`` (n + 1, dim) and ``wmax_ring`` (n + 1,) and the state ``S``; True once the
    settle condition holds at this tick (module docstring). ``S[S_SPEED]``/``S[S_JOINT]``:
    the window's COM speed and largest joint speed (NaN until a window is full)."""
    n = int(S[S_N])
    k = int(S[S_K])
    i = k % (n + 1)
    for d in range(com.shape[0]):
        com_ring[i, d] = com[d]
    w = 0.0
    for j in range(joint_speed.shape[0]):
        a = abs(joint_speed[j])
        if j == 0 or a > w or a != a:          # ndarray.max: NaN propagates
            w = a
    wmax_ring[i] = w
    k += 1
    S[S_K] = k
    if k <= n:
        return False
    j = k % (n + 1)                            # the oldest sample, n ticks ago
    ss = 0.0
    for d in range(com.shape[0]):
        x = com_ring[i, d] - com_ring[j, d]
        ss = ss + x * x
    speed = math.sqrt(ss) / S[S_WINDOW]
    wm = wmax_ring[0]
    for m in range(1, n + 1):
        a = wmax_ring[m]
        if a > wm or a != a:
            wm = a
    S[S_SPEED] = speed
    S[S_JOINT] = wm
    return t_s >= S[S_TMIN] and speed < S[S_VMAX] and wm < S[S_WMAX]


class SettleDetector:
    """Decides, tick by tick, when a standing robot has settled (the impact protocol's start):
    :func:`settle_update` on preallocated ring buffers (no allocation per tick)."""

    def __init__(self, dt_s: float, window_s: float, com_speed_mps: float, joint_speed_radps: float,
                 min_time_s: float = 0.0, dim: int = 3):
        self.n = max(1, int(round(window_s / dt_s)))
        self.window_s = self.n * dt_s
        self.v_max, self.w_max, self.t_min = float(com_speed_mps), float(joint_speed_radps), float(min_time_s)
        self.state = np.zeros(S_SIZE)
        self.state[[S_SPEED, S_JOINT]] = math.nan
        self.state[S_N], self.state[S_WINDOW], self.state[S_TMIN] = self.n, self.window_s, self.t_min
        self.state[S_VMAX], self.state[S_WMAX] = self.v_max, self.w_max
        self.com_ring = np.zeros((self.n + 1, int(dim)))
        self.wmax_ring = np.zeros(self.n + 1)

    @property
    def speed_mps(self) -> float:
        """The last computed window speed (for messages; NaN before the first full window)."""
        return float(self.state[S_SPEED])

    @property
    def joint_speed_radps(self) -> float:
        return float(self.state[S_JOINT])

    def update(self, t_s: float, com: np.ndarray, joint_speed: np.ndarray) -> bool:
        """Feed one tick; True once the settle condition holds at this tick."""
        c = np.asarray(com, dtype=float).reshape(-1)
        if c.shape[0] != self.com_ring.shape[1]:
            raise ValueError(f"SettleDetector: com has {c.shape[0]} values, the detector {self.com_ring.shape[1]}")
        w = np.asarray(joint_speed, dtype=float).reshape(-1)
        return bool(settle_update(self.state, self.com_ring, self.wmax_ring, float(t_s), c, w))
