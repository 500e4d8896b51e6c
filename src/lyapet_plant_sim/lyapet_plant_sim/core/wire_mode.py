"""The wire set-up of a run: ``standard`` (every ROS tool works) or ``lean`` (what a
constrained control link can carry), and the levers lean is made of (lyapet's own; the
argument and the measured saving of each lever are in ``docs/network.md``).

A set-up is ``standard``, ``lean`` (every lever), or levers joined by ``+``
(``state_best_effort+no_events``), so that each lever can be measured on its own. Node
levers change what the nodes create and send; DDS levers change the Fast DDS profile and
the discovery (:mod:`lyapet_ros.net.lean_profile` writes them). The module is ROS-free.
"""
from __future__ import annotations

from lyapet_plant_sim.core.params import ParameterError

__all__ = ["LEVERS", "NODE_LEVERS", "DDS_LEVERS", "levers", "check_wire", "is_lean",
           "WIRE_ALLOWED"]

#: lever -> what it does, in the order lean applies them
LEVERS = {
    "state_best_effort": "the monitor reads the state stream best effort: it acknowledges "
                         "none of the 100 samples a second (a lost state is a sample not "
                         "checked, counted as missed)",
    "no_events": "no event records on the wire: the meter rebuilds them from the controls it "
                 "receives (one event per authentic control; sigma changes are still sent)",
    "few_endpoints": "no parameter services, type-description service or /rosout on the "
                     "nodes: fewer endpoints to discover and announce (ros2 param and "
                     "ros2 service cannot reach them; logs go to stderr)",
    "discovery_server": "a Fast DDS discovery server instead of multicast SPDP/SEDP: each "
                        "participant announces itself and its endpoints once, to the server",
    "one_copy_control": "the control readers listen on one multicast address: a control "
                        "crosses the control link once for all its readers",
    "link_timing": "heartbeat, announcement and lease periods fitted to a slow link",
}
#: levers that change the nodes
NODE_LEVERS = ("state_best_effort", "no_events", "few_endpoints")
#: levers that change the DDS profile or the discovery
DDS_LEVERS = ("discovery_server", "one_copy_control", "link_timing")
WIRE_ALLOWED = ("'standard', 'lean', or levers joined by '+' from: " + ", ".join(LEVERS))


def levers(wire: str) -> frozenset:
    """The levers of a wire set-up (``standard``: none).

    Raises
    ------
    ParameterError
        An unknown set-up or lever (named, with what is allowed).
    """
    if wire == "standard":
        return frozenset()
    if wire == "lean":
        return frozenset(LEVERS)
    parts = wire.split("+") if isinstance(wire, str) else [None]
    if not parts or any(p not in LEVERS for p in parts):
        raise ParameterError("wire", wire, WIRE_ALLOWED)
    return frozenset(parts)


def check_wire(wire: str) -> str:
    """``wire`` if it names a set-up (see :func:`levers`), else raise ParameterError."""
    levers(wire)
    return wire


def is_lean(wire: str, lever: str) -> bool:
    """Whether ``wire`` pulls ``lever``."""
    return lever in levers(wire)
