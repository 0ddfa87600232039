"""Optional ROS 2 adapter: the rig as a :class:`~anodec.rig.Rig` over ROS 2 topics (needs ``rclpy``).

The paper's lab PC talks to the embedded computer "through Ethernet and ROS".
Where the embedded side speaks ROS 2 instead of the UDP protocol of
``docs/protocol.md``, :class:`Ros2Rig` publishes the command and subscribes to
the angle:

* ``<ns>/u`` (``std_msgs/Float64``, bar): difference pressure, once per period;
* ``<ns>/phi`` (``std_msgs/Float64``, rad): measured angle, 100 Hz;
* ``<ns>/safe_stop`` (``std_msgs/Empty``): latched u = 0 on the embedded side.

It keeps the driver's essential safety (arming, absolute deadlines, clipping,
stale / NaN / angle-limit stop with :class:`~anodec.rig.udp.SafeStop`, stop on
Ctrl-C and on exceptions) but not the ACKs, status query or recorder of
:class:`~anodec.rig.udp.UdpRig`; prefer the UDP driver. Importing this module
without ``rclpy`` raises ``ImportError`` with an explanation. CI has no ROS 2:
``tests/test_rig_ros2.py`` runs the adapter's logic (topics, arming, clipping, the safe
stops) against a fake ``rclpy``; a real ROS 2 graph is not tested.
"""

from __future__ import annotations

import math
import time
from typing import Mapping

try:
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import Empty, Float64
except ImportError as exc:  # pragma: no cover - depends on the ROS 2 installation
    raise ImportError("anodec.rig.ros2 needs ROS 2 (rclpy, std_msgs); source your ROS 2 setup.bash, "
                      "or use anodec.rig.UdpRig") from exc

from .protocol import StopReason
from .realtime import wait_until
from .udp import DEFAULT_LIMITS, RigNotArmed, SafeStop

__all__ = ["Ros2Rig"]


class Ros2Rig:  # pragma: no cover - needs a ROS 2 graph
    """A :class:`~anodec.rig.Rig` over ROS 2 topics.

    Parameters
    ----------
    namespace : str
        Topic prefix (``/anodec``).
    limits : mapping, optional
        ``dt, u_min, u_max, phi_min, phi_max`` (default :data:`~anodec.rig.udp.DEFAULT_LIMITS`;
        the paper's per-setup values: ``anodec.paper.setups.RIG_LIMITS``).
    stale_timeout : float
        Safe stop if no angle arrived for this long (s).
    angle_limits : (float, float), optional
        Allowed angle range (default phi range +- 0.15 rad).
    saturation_time : float
        Seconds of u = u_max in :meth:`reset`.
    """

    dt: float
    u_min: float
    u_max: float
    phi_min: float
    phi_max: float

    def __init__(self, namespace: str = "/anodec", *, limits: Mapping[str, float] | None = None, stale_timeout: float = 0.030,
                 angle_limits: tuple[float, float] | None = None, saturation_time: float = 3.0) -> None:
        for k, v in {**DEFAULT_LIMITS, **(limits or {})}.items():
            setattr(self, k, v)
        self.stale_timeout = stale_timeout
        self.angle_limits = angle_limits or (self.phi_min - 0.15, self.phi_max + 0.15)
        self.saturation_time = saturation_time
        if not rclpy.ok():
            rclpy.init()
        self.node = Node("anodec_rig")
        self._pub_u = self.node.create_publisher(Float64, f"{namespace}/u", 1)
        self._pub_stop = self.node.create_publisher(Empty, f"{namespace}/safe_stop", 1)
        self._phi, self._rx_ns = math.nan, 0
        self.node.create_subscription(Float64, f"{namespace}/phi", self._on_phi, 1)
        self._armed, self._k, self._t0 = False, 0, 0
        self.period_ns = int(round(self.dt * 1e9))

    def _on_phi(self, msg) -> None:
        self._phi, self._rx_ns = float(msg.data), time.monotonic_ns()

    def _poll(self, timeout: float) -> None:
        rclpy.spin_once(self.node, timeout_sec=timeout)

    def _send(self, u: float) -> None:
        self._pub_u.publish(Float64(data=float(min(max(u, self.u_min), self.u_max))))

    def _stop(self, reason: StopReason, detail: str) -> SafeStop:
        self._armed = False
        for _ in range(3):
            self._pub_stop.publish(Empty())
            self._send(0.0)
        return SafeStop(reason, detail)

    def _sample(self, now: int) -> float:
        age = (now - self._rx_ns) / 1e9
        if age > self.stale_timeout:
            raise self._stop(StopReason.STALE, f"no angle for {age * 1e3:.1f} ms")
        if not math.isfinite(self._phi):
            raise self._stop(StopReason.NONFINITE, f"angle {self._phi!r}")
        if not self.angle_limits[0] <= self._phi <= self.angle_limits[1]:
            raise self._stop(StopReason.ANGLE_LIMIT, f"angle {self._phi:.4f} outside {self.angle_limits}")
        return self._phi

    def arm(self) -> None:
        """Allow reset/step (the embedded side must be armed by its own means)."""
        self._armed = True

    def reset(self) -> float:
        """Hold u_max for ``saturation_time`` s on the grid; return phi_0."""
        if not self._armed:
            raise RigNotArmed("Ros2Rig.reset() before arm()")
        try:
            start = time.monotonic_ns()
            n = int(round(self.saturation_time / self.dt))
            for j in range(1, n + 1):
                self._send(self.u_max)
                wait_until(start + j * self.period_ns, self._poll)
            self._t0, self._k = start + n * self.period_ns, 0
            return self._sample(time.monotonic_ns())
        except SafeStop:
            raise
        except BaseException as exc:
            self._stop(StopReason.EXCEPTION, repr(exc))
            raise

    def step(self, u: float) -> float:
        """Publish u, wait for the next deadline, return the newest angle."""
        if not self._armed:
            raise RigNotArmed("Ros2Rig.step() before arm()")
        try:
            if not math.isfinite(float(u)):
                raise self._stop(StopReason.NONFINITE, f"command {u!r}")
            self._send(float(u))
            self._k += 1
            return self._sample(wait_until(self._t0 + self._k * self.period_ns, self._poll))
        except SafeStop:
            raise
        except BaseException as exc:
            self._stop(StopReason.EXCEPTION, repr(exc))
            raise

    def close(self) -> None:
        """Safe stop and destroy the node."""
        self._stop(StopReason.USER, "close()")
        self.node.destroy_node()

    def __enter__(self) -> "Ros2Rig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
