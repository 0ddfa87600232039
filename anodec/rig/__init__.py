"""Plants for ANODEC: the :class:`Rig` protocol, the UDP driver for the real rig, its emulator.

``anodec.protocols``: the :class:`Rig` protocol (re-exported here); ``protocol``: the wire format (``docs/protocol.md``);
``udp``: :class:`UdpRig`, the host-side driver with its safety layer, and its options :class:`UdpRigOptions`;
``realtime``: deadline loop, jitter statistics, trial recorder;
``emulator``: the embedded side in software (``python -m anodec.rig.emulator``);
``campaign``: every emulator fault and protocol attack against the driver (``python -m anodec.rig.campaign``);
``ros2``: optional ROS 2 adapter (needs ``rclpy``). See ``docs/rig.md``.
"""

from ..protocols import Rig, check_rig
from .protocol import ProtocolError, StopReason
from .realtime import JitterStats, TrialRecorder, jitter_stats
from .udp import DEFAULT_LIMITS, RigNotArmed, SafeStop, StopNotAcknowledged, UdpRig, UdpRigOptions, query_status

__all__ = [
    "Rig",
    "check_rig",
    "UdpRig",
    "UdpRigOptions",
    "SafeStop",
    "StopNotAcknowledged",
    "RigNotArmed",
    "StopReason",
    "ProtocolError",
    "DEFAULT_LIMITS",
    "query_status",
    "TrialRecorder",
    "JitterStats",
    "jitter_stats",
]
