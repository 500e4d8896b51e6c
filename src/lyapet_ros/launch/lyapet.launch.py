"""``ros2 launch lyapet_ros lyapet.launch.py config:=acc_distance``: the three nodes of a run,
as ``lyapet run --processes`` starts them.

traffic_meter, trigger_monitor and plant_sim, each from its console script with the
scenario's params file (``--ros-args --params-file CONFIG``) and the settings a run needs:
the plant waits for the monitor's and the meter's state subscriptions; when the run is
over the meter prints its summary, writes its report and exits. Arguments (``ros2 launch
lyapet_ros lyapet.launch.py --show-args``):

* ``config``: a params file, or the name of one installed in ``share/lyapet_ros/config``
  (default ``acc_distance``);
* ``auth_key_file``: the run's key file (``lyapet keygen FILE``); empty: unauthenticated;
* ``report``: where the meter writes its JSON report (default ``lyapet_report.json``);
* ``namespace``: the ROS namespace of the three nodes (default: none);
* every other parameter of the nodes (``t_end:=5 sigma:=0.5 clock_mode:=realtime``,
  ``x0:='[35.0, 20.0, 0.0]'``, ``model_params.v0:=25.0``): given as ``-p NAME:=VALUE`` after
  the params file -- a setting of the run's shared configuration to every node (it is
  part of the run's identity), a node's own setting to that node -- read and checked as
  ``-p`` is (empty, the default: the params file's value).

The params file goes to the nodes as it is given (launch_ros would drop a path that is
not a file, and the plant would then complain of its ``x0``): a file that does not exist
or cannot be read is one line from every node, which exits 2. When the run is over each
node exits on its own (``exit_when_complete``): the plant after its final sample, the
meter once its books are closed, the monitor once the plant has left; a monitor that exits
while the plant runs shuts the others down (SIGINT: each exits 0). A node that exits with
another code than 0 -- the plant's run failed (1), a parameter was refused (2) -- ends
``ros2 launch`` with exit code 1 and an ERROR naming the node and its code; a complete run
ends it with 0.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from lyapet_ros.core.launch_args import overrides

ARGUMENTS = (
    ("config", "acc_distance", "a params file, or a scenario installed in "
                               "share/lyapet_ros/config (acc_distance, acc_speed, ...)"),
    ("auth_key_file", "", "the run's key file, mode 0600 (lyapet keygen FILE); empty: "
                          "unauthenticated"),
    ("report", "lyapet_report.json", "the traffic meter's JSON report"),
    ("namespace", "", "ROS namespace of the three nodes"),
)
#: the nodes' parameters, each a launch argument (but those above)
OVERRIDES = overrides(skip=tuple(name for name, _, _ in ARGUMENTS))
PACKAGES = {"traffic_meter": "lyapet_ros", "trigger_monitor": "lyapet_ros",
            "plant_sim": "lyapet_plant_sim"}


class NodeExited(RuntimeError):
    """A node of the run exited with another code than 0: launch stops with exit code 1."""


def params_file(config: str) -> str:
    """``config`` as a params file: a path as it is, a bare name from the installed share
    (passed on whether or not it exists: every node then says what is wrong with it)."""
    if os.sep in config or config.endswith((".yaml", ".yml")):
        return os.path.abspath(config)
    return os.path.join(get_package_share_directory("lyapet_ros"), "config",
                        f"{config}.yaml")


def ros_arguments(name: str, cfg: str, fixed: dict, given: dict) -> list:
    """The params file, then the launch's settings for node ``name``, then the overrides
    given on the command line for the parameters it declares (later ones win)."""
    args = ["--params-file", cfg]
    for key, value in fixed.items():
        args += ["-p", f"{key}:={value}"]
    for o in OVERRIDES:
        if name in o.given_to and given.get(o.name, "") != "":
            args += ["-p", f"{o.name}:={given[o.name]}"]
    return args


def on_exit(name: str, exited: set):
    """What launch does when node ``name`` exits (see the module docstring); ``exited``:
    the nodes of the run that have exited so far, shared by the three handlers."""
    def handler(event, _context):
        exited.add(name)
        if event.returncode != 0:
            raise NodeExited(f"{name} exited with code {event.returncode}")
        if name != "trigger_monitor" or "plant_sim" in exited:
            # the run is over: every node leaves on its own (a signal now could reach a
            # node while it exits, and launch would lose its exit code)
            return []
        return [EmitEvent(event=Shutdown(reason=f"{name} exited"))]   # mid-run
    return handler


def nodes(context):
    """The three nodes and their exit handlers, once the arguments are known."""
    given = {a: LaunchConfiguration(a).perform(context)
             for a in [n for n, _, _ in ARGUMENTS] + [o.name for o in OVERRIDES]}
    cfg = params_file(given["config"])
    key = {"auth_key_file": given["auth_key_file"]} if given["auth_key_file"] else {}
    fixed = {"traffic_meter": {**key, "report": os.path.abspath(given["report"])},
             "trigger_monitor": key, "plant_sim": {**key, "wait_for_subscribers": 2}}
    out, exited = [], set()
    for name in ("traffic_meter", "trigger_monitor", "plant_sim"):
        node = Node(package=PACKAGES[name], executable=name, name=name,
                    namespace=given["namespace"] or None, output="screen",
                    ros_arguments=ros_arguments(name, cfg, fixed[name], given))
        out += [node, RegisterEventHandler(OnProcessExit(target_action=node,
                                                         on_exit=on_exit(name, exited)))]
    return out


def generate_launch_description():
    """The launch description (see the module docstring)."""
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, default, text in ARGUMENTS]
        + [DeclareLaunchArgument(o.name, default_value="", description=o.description)
           for o in OVERRIDES]
        + [OpaqueFunction(function=nodes)])
