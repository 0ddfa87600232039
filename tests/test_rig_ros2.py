"""The ROS 2 adapter (``anodec.rig.ros2``) without ROS 2: a fake ``rclpy`` / ``std_msgs`` in ``sys.modules``.

The fake graph is one in-process node: a publish is recorded, and ``spin_once`` hands the angle the test
queued to the ``<ns>/phi`` subscription. What this checks is the adapter's own logic (topics, clipping,
arming, the stale / NaN / angle-limit stops and the safe stop they publish, close); the ROS 2 transport
itself is not exercised (no ROS 2 in CI).
"""

from __future__ import annotations

import contextlib
import importlib
import math
import sys
import time
import types

import pytest

from anodec.rig.protocol import StopReason
from anodec.rig.udp import RigNotArmed, SafeStop


class _Msg:
    def __init__(self, data=None) -> None:
        self.data = data


class Float64(_Msg):
    pass


class Empty(_Msg):
    pass


class _Publisher:
    def __init__(self, graph: "_Graph", topic: str) -> None:
        self.graph, self.topic = graph, topic

    def publish(self, msg) -> None:
        self.graph.published.append((self.topic, msg))


class _Graph:
    """State of the fake ROS 2 world: what was published, the angle the plant sends next."""

    def __init__(self) -> None:
        self.published: list = []
        self.subscriptions: dict = {}
        self.phi: float | None = 0.1  # None: the plant sends nothing (stale)
        self.initialised = False
        self.destroyed = False

    def commands(self) -> list[float]:
        return [m.data for t, m in self.published if t.endswith("/u")]

    def stops(self) -> int:
        return sum(t.endswith("/safe_stop") for t, _ in self.published)


@pytest.fixture
def ros(monkeypatch):
    graph = _Graph()

    class Node:
        def __init__(self, name: str) -> None:
            self.name = name

        def create_publisher(self, msg_type, topic, depth):
            return _Publisher(graph, topic)

        def create_subscription(self, msg_type, topic, callback, depth):
            graph.subscriptions[topic] = (msg_type, callback)

        def destroy_node(self) -> None:
            graph.destroyed = True

    def spin_once(node, timeout_sec=None):
        if graph.phi is not None:
            for topic, (msg_type, callback) in graph.subscriptions.items():
                if topic.endswith("/phi"):
                    callback(msg_type(data=graph.phi))

    rclpy = types.ModuleType("rclpy")
    rclpy.ok = lambda: graph.initialised  # type: ignore[attr-defined]
    rclpy.init = lambda: setattr(graph, "initialised", True)  # type: ignore[attr-defined]
    rclpy.spin_once = spin_once  # type: ignore[attr-defined]
    node_mod = types.ModuleType("rclpy.node")
    node_mod.Node = Node  # type: ignore[attr-defined]
    std_msgs = types.ModuleType("std_msgs")
    msg_mod = types.ModuleType("std_msgs.msg")
    msg_mod.Float64, msg_mod.Empty = Float64, Empty  # type: ignore[attr-defined]
    for name, mod in (("rclpy", rclpy), ("rclpy.node", node_mod), ("std_msgs", std_msgs), ("std_msgs.msg", msg_mod)):
        monkeypatch.setitem(sys.modules, name, mod)
    with _fresh_import() as module:
        yield module, graph


@contextlib.contextmanager
def _fresh_import():
    """Import ``anodec.rig.ros2`` afresh (against whatever ``sys.modules`` holds now); afterwards, restore what was there."""
    import anodec.rig

    saved_module = sys.modules.pop("anodec.rig.ros2", None)
    saved_attr = anodec.rig.__dict__.pop("ros2", None)
    try:
        yield importlib.import_module("anodec.rig.ros2")
    finally:
        sys.modules.pop("anodec.rig.ros2", None)
        anodec.rig.__dict__.pop("ros2", None)
        if saved_module is not None:
            sys.modules["anodec.rig.ros2"] = saved_module
        if saved_attr is not None:
            anodec.rig.ros2 = saved_attr  # type: ignore[attr-defined]


def _rig(module, **kw):
    # a short period and reset keep the test fast; the deadlines are real monotonic-clock waits
    limits = {"dt": 0.002, "u_min": -4.0, "u_max": 5.0, "phi_min": -1.0, "phi_max": 1.0}
    return module.Ros2Rig("/arm", limits=limits, saturation_time=0.01, stale_timeout=kw.pop("stale_timeout", 1.0), **kw)


def test_without_rclpy_the_import_error_says_what_to_do(monkeypatch):
    monkeypatch.setitem(sys.modules, "rclpy", None)  # None in sys.modules: `import rclpy` raises ImportError
    with pytest.raises(ImportError, match="needs ROS 2 .*rclpy.*UdpRig"), _fresh_import():
        pass


def test_topics_arming_reset_clipped_steps_and_close(ros):
    module, graph = ros
    rig = _rig(module)
    assert graph.initialised and set(graph.subscriptions) == {"/arm/phi"}
    assert (rig.dt, rig.u_min, rig.u_max, rig.angle_limits) == (0.002, -4.0, 5.0, (-1.15, 1.15))
    with pytest.raises(RigNotArmed):
        rig.reset()
    with pytest.raises(RigNotArmed):
        rig.step(0.0)
    assert graph.published == []
    rig.arm()
    assert rig.reset() == pytest.approx(0.1)
    assert graph.commands() == [5.0] * 5  # u_max for saturation_time / dt periods
    graph.phi = 0.25
    assert rig.step(9.0) == pytest.approx(0.25) and rig.step(-9.0) == pytest.approx(0.25)
    assert graph.commands()[-2:] == [5.0, -4.0]  # clipped to [u_min, u_max]
    assert all(t in ("/arm/u", "/arm/safe_stop") for t, _ in graph.published)
    with rig:
        pass  # __exit__ closes: a safe stop (three times, with u = 0) and the node destroyed
    assert graph.stops() == 3 and graph.commands()[-3:] == [0.0, 0.0, 0.0] and graph.destroyed
    with pytest.raises(RigNotArmed):
        rig.step(0.0)


@pytest.mark.parametrize("case, reason", [("nan_angle", StopReason.NONFINITE), ("angle_limit", StopReason.ANGLE_LIMIT),
                                          ("nan_command", StopReason.NONFINITE), ("stale", StopReason.STALE)])
def test_each_fault_is_a_safe_stop_that_publishes_u_zero(ros, case, reason):
    module, graph = ros
    rig = _rig(module, stale_timeout=0.005 if case == "stale" else 1.0)
    rig.arm()
    rig.reset()
    n_before = len(graph.published)
    u = 1.0
    if case == "nan_angle":
        graph.phi = math.nan
    elif case == "angle_limit":
        graph.phi = 1.3
    elif case == "nan_command":
        u = math.nan
    else:
        graph.phi = None  # the plant falls silent; 20 ms later the newest angle is older than the 5 ms stale_timeout
        time.sleep(0.02)
    with pytest.raises(SafeStop) as info:
        rig.step(u)
    assert info.value.reason == reason
    new = graph.published[n_before:]
    assert sum(t == "/arm/safe_stop" for t, _ in new) == 3 and [m.data for t, m in new if t == "/arm/u"][-3:] == [0.0] * 3
    with pytest.raises(RigNotArmed):  # a stop disarms
        rig.step(0.0)


def test_an_exception_while_waiting_stops_the_plant(ros, monkeypatch):
    module, graph = ros
    rig = _rig(module)
    rig.arm()
    rig.reset()

    def interrupted(node, timeout_sec=None):
        raise KeyboardInterrupt

    monkeypatch.setattr(sys.modules["rclpy"], "spin_once", interrupted)
    with pytest.raises(KeyboardInterrupt):
        rig.step(1.0)
    assert graph.stops() == 3 and not rig._armed
