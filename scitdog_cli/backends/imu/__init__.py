"""IMU plugins chosen by name (``udp`` bridge, ``mip`` MicroStrain serial); see :mod:`.base`."""
from .base import ImuSample, ImuSource, ImuStats, get_imu, imu_names, register_imu

__all__ = ["ImuSample", "ImuSource", "ImuStats", "get_imu", "imu_names", "register_imu"]
