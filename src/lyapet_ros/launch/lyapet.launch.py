"""``ros2 launch lyapet_ros lyapet.launch.py config:=acc_distance``: the three nodes of a run,
as ``lyapet run --processes`` starts them.

traffic_meter, trigger_monitor and plant_sim, each from its console script with the
scenario's params file (``--ros-args --params-file CONFIG``) and the settings a run needs:
the plant waits for the monitor's and the meter's state subscriptions, the meter writes its
report and exits when the run is over, and launch then shuts the others down (SIGINT: every
node exits 0). Arguments (``ros2 launch lyapet_ros lyapet.launch.py --show-args``):

* ``config``: a params file, or the name of one installed in ``share/lyapet_ros/config``
  (default ``acc_distance``);
* ``auth_key_file``: the run's key file (``lyapet keygen FILE``); empty: unauthenticated;
* ``report``: where the meter writes its JSON report (default ``lyapet_report.json``);
* ``namespace``: the ROS namespace of the three nodes (default: none).
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

ARGUMENTS = (
    ("config", "acc_distance", "a params file, or a scenario installed in "
                               "share/lyapet_ros/config (acc_distance, acc_speed, ...)"),
    ("auth_key_file", "", "the run's key file, mode 0600 (lyapet keygen FILE); empty: "
                          "unauthenticated"),
    ("report", "lyapet_report.json", "the traffic meter's JSON report"),
    ("namespace", "", "ROS namespace of the three nodes"),
)


def params_file(config: str) -> str:
    """``config`` as a params file: a path as it is, a bare name from the installed share."""
    if os.sep in config or config.endswith((".yaml", ".yml")):
        return config
    return os.path.join(get_package_share_directory("lyapet_ros"), "config",
                        f"{config}.yaml")


def nodes(context):
    """The three nodes, once the arguments are known."""
    arg = {name: LaunchConfiguration(name).perform(context) for name, _, _ in ARGUMENTS}
    cfg = params_file(arg["config"])
    common = {"auth_key_file": arg["auth_key_file"]}
    ns = arg["namespace"] or None
    meter = Node(package="lyapet_ros", executable="traffic_meter", name="traffic_meter",
                 namespace=ns, output="screen",
                 parameters=[cfg, {**common, "report": os.path.abspath(arg["report"]),
                                   "exit_when_complete": True}])
    monitor = Node(package="lyapet_ros", executable="trigger_monitor",
                   name="trigger_monitor", namespace=ns, output="screen",
                   parameters=[cfg, common])
    plant = Node(package="lyapet_plant_sim", executable="plant_sim", name="plant_sim",
                 namespace=ns, output="screen",
                 parameters=[cfg, {**common, "wait_for_subscribers": 2}])
    over = RegisterEventHandler(OnProcessExit(target_action=meter, on_exit=[
        EmitEvent(event=Shutdown(reason="the traffic meter wrote its report"))]))
    return [meter, monitor, plant, over]


def generate_launch_description():
    """The launch description (see the module docstring)."""
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, default, text in ARGUMENTS] + [OpaqueFunction(function=nodes)])
