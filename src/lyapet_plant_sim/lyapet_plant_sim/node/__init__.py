"""The ``plant_sim`` node (:mod:`.plant_sim`) and what every lyapet node shares: the
console scripts' ``main`` (:mod:`.main`) and ROS parameters declared from the params
dataclasses (:mod:`.parameters`)."""
