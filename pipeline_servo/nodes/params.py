"""Node parameters: :class:`ParamSpec`, :func:`declare_parameters` and the shared specs.

A :class:`ParamSpec` is one declared parameter (type from its default, range, list length,
choices, read-only); :func:`declare_parameters` declares a node's specs and refuses invalid values
at start-up (the declaration raises) and at run time (``set_parameters`` is refused).
:data:`COMMAND_DURABILITY_SPEC` and :data:`OPENCV_THREADS_SPEC` are declared by several nodes.

Only rclpy API present in ROS 2 Jazzy (rclpy 7.x) is used.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter


class ParameterSpecError(ValueError):
    """A parameter value outside its documented domain (wrong length, range, choice)."""


# ======================================================================== parameters
@dataclass(frozen=True)
class ParamSpec:
    """One declared node parameter.

    ``default`` fixes the type (bool, int, float, str, list of float). ``range`` = (low, high)
    applies to a number or to every element of a list; ``length`` is the required list length;
    ``choices`` the allowed strings. ``read_only`` parameters can only be set at start-up
    (overrides or a params file).
    """

    name: str
    default: Any
    description: str
    range: tuple[float, float] | None = None
    read_only: bool = False
    length: int | None = None
    choices: tuple[str, ...] | None = None

    def descriptor(self) -> ParameterDescriptor:
        """The ``ParameterDescriptor`` (description, constraints text, range, read-only)."""
        d = ParameterDescriptor(name=self.name, description=self.description,
                                read_only=self.read_only)
        constraints = []
        if self.range is not None:
            lo, hi = self.range
            constraints.append(f"each value in [{lo}, {hi}]")
            if isinstance(self.default, bool):
                pass
            elif isinstance(self.default, int):
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
            elif isinstance(self.default, float):
                d.floating_point_range = [
                    FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)
                ]
        if self.length is not None:
            constraints.append(f"exactly {self.length} values")
        if self.choices is not None:
            constraints.append("one of " + ", ".join(self.choices))
        d.additional_constraints = "; ".join(constraints)
        return d

    def check(self, value: Any) -> str | None:
        """``None`` if ``value`` is acceptable, else the reason it is refused."""
        if self.choices is not None and value not in self.choices:
            return f"{self.name} must be one of {list(self.choices)}, got {value!r}"
        if isinstance(self.default, (list, tuple)):
            vals = list(value)
            if self.length is not None and len(vals) != self.length:
                return f"{self.name} must have {self.length} values, got {len(vals)}"
        elif isinstance(self.default, (int, float)) and not isinstance(self.default, bool):
            vals = [value]
        else:
            return None
        for v in vals:
            if not math.isfinite(float(v)):
                return f"{self.name} must be finite, got {value!r}"
            if self.range is not None and not (self.range[0] <= float(v) <= self.range[1]):
                return f"{self.name} must lie in [{self.range[0]}, {self.range[1]}], got {value!r}"
        return None


COMMAND_DURABILITY_SPEC = ParamSpec(
    "command_durability", "volatile",
    "durability of borders, references and wrench: volatile (matches every publisher and "
    "subscriber) or transient_local (a subscription that matches late still gets the last 10 "
    "messages; it then needs transient_local publishers: the lockstep scenarios, where a first "
    "message lost to a late DDS match would change the run)",
    read_only=True, choices=("volatile", "transient_local"))
"""The parameter of :func:`~pipeline_servo.nodes.qos.command_qos`, declared by the detector, the
outer and the inner loop."""

OPENCV_THREADS_SPEC = ParamSpec(
    "opencv_threads", 1,
    "threads of OpenCV's parallel loops in this process (cv2.setNumThreads at start). 1 "
    "(default): the images here are small, and on a small computer a thread pool per process "
    "costs more CPU than it saves (in a lockstep run on 2 cores the detector used 15 % less CPU "
    "with 1 than with OpenCV's default of one per core)",
    (1, 64), read_only=True)
"""The parameter of :func:`~pipeline_servo.nodes.runtime.set_opencv_threads`, declared by the
detector and the simulator."""


def declare_parameters(
    node: Node,
    specs: Iterable[ParamSpec],
    validate: Callable[[dict[str, Any]], str | None] | None = None,
    on_change: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Declare ``specs`` on ``node`` and refuse invalid values, at start-up and at run time.

    A set-parameters callback is installed *before* the declaration, so an invalid override or
    params-file value makes the declaration raise (``InvalidParameterValueException``, with the
    reason) instead of starting a node with it. At run time an invalid ``set_parameters`` is
    refused with ``SetParametersResult(successful=False, reason=...)``. ``validate`` checks the
    whole candidate set (cross-parameter consistency, e.g. a positive-definite model) and returns
    a reason or ``None``; ``on_change`` receives the accepted full set after a run-time change.

    Returns the declared values by name (lists as Python lists).
    """
    specs = list(specs)
    by_name = {s.name: s for s in specs}
    current: dict[str, Any] = {s.name: _plain(s.default) for s in specs}
    declared: set[str] = set()

    def on_set(params: list[Parameter]) -> SetParametersResult:
        candidate = dict(current)
        mine = [p for p in params if p.name in by_name]
        for p in mine:
            reason = by_name[p.name].check(p.value)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
            candidate[p.name] = _plain(p.value)
        complete = len(declared) == len(specs)  # declaration happens one parameter at a time
        if validate is not None and mine and complete:
            reason = validate(candidate)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
        current.update({p.name: candidate[p.name] for p in mine})
        if on_change is not None and mine and complete:
            on_change(dict(current))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    for s in specs:
        node.declare_parameter(s.name, _param_default(s.default), s.descriptor())
        declared.add(s.name)
        current[s.name] = _plain(node.get_parameter(s.name).value)
    if validate is not None:
        reason = validate(dict(current))
        if reason is not None:
            raise ParameterSpecError(reason)
    return dict(current)


def _param_default(v: Any) -> Any:
    if isinstance(v, tuple):
        return [float(x) for x in v]
    if isinstance(v, list):
        return [float(x) for x in v]
    return v


def _plain(v: Any) -> Any:
    if isinstance(v, (list, tuple, np.ndarray)) or type(v).__name__ == "array":
        return [float(x) for x in v]
    return v

