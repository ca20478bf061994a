"""The standard messages a scalar signal travels in, and the QoS of the topics.

No custom .msg packages: they do not build against the PyPI wheels (docs/dependencies.md).

Absolute pressures (unit Pa) go as ``sensor_msgs/FluidPressure`` (stamped,
variance 0 = not estimated); every other signal, a signed pressure
difference included (a signal declared ``difference``), as
``std_msgs/Float64``; SI values throughout (REP 103).

QoS: publishers offer reliable, keep last 10, volatile, which reliable and
best-effort (``qos_profile_sensor_data``) subscribers both match;
subscriptions ask for best effort, keep last 10, volatile, which reliable
and best-effort publishers both match. Every one is created with
:data:`QOS_OVERRIDES`, so ``qos_overrides./<topic>.publisher.reliability``
(``.history``, ``.depth``; ``subscription`` for a subscription) changes it
at start (``--ros-args -p`` or a params file; read-only afterwards).
"""

from __future__ import annotations

from typing import Any, Protocol

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import FluidPressure
from std_msgs.msg import Float64

from ..can.dbc import is_pressure

#: the QoS policies a user may override per topic with ``qos_overrides.<topic>.<entity>.<policy>``
QOS_OVERRIDES = QoSOverridingOptions.with_default_policies()


class ScalarSignal(Protocol):
    """What the message type depends on (a model's Signal, a DBC SignalSpec)."""

    @property
    def unit(self) -> str: ...

    @property
    def difference(self) -> bool: ...


def message_type(signal: ScalarSignal) -> type:
    """FluidPressure for an absolute pressure (:func:`~valve_emulators.can.dbc.is_pressure`, not a difference),
    Float64 for anything else."""
    return FluidPressure if is_pressure(signal.unit) and not signal.difference else Float64


def output_qos() -> QoSProfile:
    """A new profile for a publisher (rclpy's overrides change the profile they are given: one per entity)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def input_qos() -> QoSProfile:
    """A new profile for a subscription: best effort, so that a sensor driver's best-effort publisher connects."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def scalar_message(msg_type: type, value: float, stamp: Any = None) -> Any:
    """A ``msg_type`` (FluidPressure or Float64) carrying ``value``; ``stamp`` for FluidPressure."""
    if msg_type is FluidPressure:
        msg = FluidPressure()
        if stamp is not None:
            msg.header.stamp = stamp
        msg.fluid_pressure = float(value)
        msg.variance = 0.0
        return msg
    msg = Float64()
    msg.data = float(value)
    return msg
