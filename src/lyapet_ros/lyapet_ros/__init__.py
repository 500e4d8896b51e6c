"""lyapet_ros: the event-triggered CLF control core (ROS-free), its offline simulator, its
ROS 2 nodes and the ``lyapet`` command line, one layer per folder (README, "Layout").

The Python API (:mod:`lyapet_ros.api`): :class:`System`, :func:`simulate`,
:func:`compare` and :func:`run_dds`, loaded on first use (``import lyapet_ros`` stays
light for the nodes)."""

__all__ = ["System", "simulate", "compare", "run_dds"]


def __getattr__(name: str):
    if name in __all__:
        from lyapet_ros import api  # the API on first use (PEP 562)
        return getattr(api, name)
    raise AttributeError(f"module 'lyapet_ros' has no attribute {name!r}")
