"""lyapet from Python (notebooks, scripts), in the spirit of python-control: build a
:class:`System`, then :func:`simulate`, :func:`compare`, :func:`run_dds`, and
``result.plot()``. ROS-free until :func:`run_dds` runs the nodes."""
from lyapet_ros.api.run import compare, run_dds, simulate
from lyapet_ros.api.system import System

__all__ = ["System", "simulate", "compare", "run_dds"]
