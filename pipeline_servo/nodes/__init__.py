"""ROS 2 wrappers (thin shells around the pure cores).

The nodes: ``line_detector``, ``outer_loop``, ``inner_loop``, ``simulator``. What they share:

* ``qos`` — QoS profiles of the sensor and command topics;
* ``messages`` — message ↔ numpy conversion (stamps, IMU, DVL, borders, references, wrench,
  images, camera_info) and ``MessageError``;
* ``params`` — declared parameters (``ParamSpec``, ``declare_parameters``, the shared specs);
* ``diagnostics`` — ``/diagnostics``, rate meters, counters;
* ``timing`` — the control-tick grid (``TickGrid``), the wall clock of latency measurements;
* ``runtime`` — stop signals, the message pump, the teardown watchdog, ``run_node``;
* ``cdr`` — the serialized form of the high-rate messages.
"""
