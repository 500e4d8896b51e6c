"""The checks of the run every node shares (the params file's ``/**`` section), in one
place: the plant, the monitor and the meter refuse the same file with the same line.

The module is ROS-free; :func:`lyapet_plant_sim.node.parameters.declare_run` calls
:func:`check_run` for every node that declares the run.
"""
from __future__ import annotations

from lyapet_plant_sim.core.models import PlantModel
from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.core.run_config import RunConfig
from lyapet_plant_sim.core.sampling import last_sample

__all__ = ["check_run"]


def check_run(run: RunConfig, model: PlantModel) -> None:
    """Refuse a run no node can take part in: no initial state, or one of the wrong size
    or not finite (``x0``), and a sample period longer than the run (``sample_period``:
    the run would be its initial sample alone).

    Raises
    ------
    ParameterError
        Naming the parameter, its value and what is allowed.
    """
    model.check_state(run.x0, "x0")            # [] too: "3 finite numbers (d, v, a)"
    if last_sample(run.t_end, run.sample_period) < 1:
        raise ParameterError("sample_period", run.sample_period,
                             f"at most t_end = {run.t_end}")
