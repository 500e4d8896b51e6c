"""lyapet_plant_sim: the base package of lyapet.

* :mod:`.core` -- ROS-free: parameter dataclasses and params files, plant models,
  zero-order-hold flows, sampling arithmetic, the run and plant settings, the plant's loop
  logic, process settings.
* :mod:`.wire` -- the wire contract both packages' nodes use: topics and QoS, codecs,
  message authentication, the records that go over DDS, diagnostics.
* :mod:`.node` -- the ``plant_sim`` node and what every lyapet node shares (its ``main``,
  parameters declared from the dataclasses).
"""
