"""QoS profiles of the nodes' topics, and the two node parameters that choose them.

Sensor streams (camera, IMU, DVL) are best effort, or reliable in a lockstep simulation
(:func:`sensor_qos`, the node parameter ``sensor_qos``); borders, references and wrench are
reliable, volatile or transient-local (:func:`command_qos`, the node parameter
``command_durability``, :data:`~pipeline_servo.nodes.params.COMMAND_DURABILITY_SPEC`).

Only rclpy API present in ROS 2 Jazzy (rclpy 7.x) is used.
"""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

from pipeline_servo.nodes.params import ParameterSpecError

# ======================================================================== QoS
SENSOR_QOS: QoSProfile = qos_profile_sensor_data
"""Camera, IMU and DVL: best effort, keep last 5, volatile (``rclpy.qos_profile_sensor_data``).

A best-effort subscriber matches both best-effort and reliable publishers.
"""

RELIABLE_SENSOR_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""Sensor streams when every sample matters (lockstep simulation): reliable, keep last 10."""

COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""References, wrench and borders: reliable, keep last 10, volatile."""

LATCHED_COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
""":data:`COMMAND_QOS` with transient-local durability: a reader that matches a writer late
still gets the writer's last 10 messages (both ends must be transient-local)."""


def command_qos(durability: str) -> QoSProfile:
    """QoS of borders, references and wrench for the parameter ``command_durability``."""
    if durability == "volatile":
        return COMMAND_QOS
    if durability == "transient_local":
        return LATCHED_COMMAND_QOS
    raise ParameterSpecError(
        f"command_durability must be 'volatile' or 'transient_local', got {durability!r}")


def sensor_qos(mode: str) -> QoSProfile:
    """QoS of the sensor topics for the node parameter ``sensor_qos`` (best_effort|reliable)."""
    if mode == "best_effort":
        return SENSOR_QOS
    if mode == "reliable":
        return RELIABLE_SENSOR_QOS
    raise ParameterSpecError(f"sensor_qos must be 'best_effort' or 'reliable', got {mode!r}")
