"""Plants for ANODEC: the :class:`Rig` protocol, the UDP driver for the real rig, its emulator.

``base``: the protocol; ``protocol``: the wire format (``docs/protocol.md``);
``udp``: :class:`UdpRig`, the host-side driver with its safety layer;
``realtime``: deadline loop, jitter statistics, trial recorder;
``emulator``: the embedded side in software (``python -m anodec.rig.emulator``);
``campaign``: every emulator fault and protocol attack against the driver (``python -m anodec.rig.campaign``);
``ros2``: optional ROS 2 adapter (needs ``rclpy``). See ``docs/rig.md``.
"""

from .base import Rig, check_rig
from .protocol import ProtocolError, StopReason
from .realtime import JitterStats, TrialRecorder, jitter_stats
from .udp import SETUPS, RigNotArmed, SafeStop, UdpRig, query_status

__all__ = [
    "Rig",
    "check_rig",
    "UdpRig",
    "SafeStop",
    "RigNotArmed",
    "StopReason",
    "ProtocolError",
    "SETUPS",
    "query_status",
    "TrialRecorder",
    "JitterStats",
    "jitter_stats",
]
