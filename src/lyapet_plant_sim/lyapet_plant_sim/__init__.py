"""lyapet_plant_sim: the base package of lyapet.

* ROS-free core: parameter dataclasses (:mod:`.params`, :mod:`.params_file`), sampling
  arithmetic (:mod:`.sampling`), plant models (:mod:`.models`), zero-order-hold flows
  (:mod:`.flow`), the settings every node shares (:mod:`.config`) and the plant's loop
  logic (:mod:`.plant_loop`).
* :mod:`.ros`: the wire contract both packages' nodes use (topics, QoS, codecs,
  diagnostics, parameters, the console scripts' ``main``).
* :mod:`.plant_sim_node`: the ``plant_sim`` node.
"""
