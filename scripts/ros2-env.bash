# The official ROS 2 Jazzy command line and launch of .venv-ros2 (scripts/setup makes it)
# set up as on a ROS 2 install, in the shell that sources this file (as
# /opt/ros/jazzy/setup.bash would be):
#
#   source scripts/ros2-env.bash
#   ros2 interface show sensor_msgs/msg/JointState
#
# It puts .venv-ros2/bin on PATH and the environment's prefix on AMENT_PREFIX_PATH (the
# PyPI wheels keep their ament index there, and nothing else sets it), selects Fast DDS and
# sets ROS_DISTRO. A colcon workspace of lyapet is sourced after it, as over a ROS install
# (source install/setup.bash). LYAPET_ROS2_VENV names another environment.
_lyapet_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)"
_lyapet_venv="${LYAPET_ROS2_VENV:-$_lyapet_root/.venv-ros2}"
if [ ! -x "$_lyapet_venv/bin/ros2" ]; then
  echo "ros2-env.bash: $_lyapet_venv/bin/ros2 not found: run scripts/setup first" >&2
  unset _lyapet_root _lyapet_venv
  return 1 2>/dev/null || exit 1
fi
case ":$PATH:" in
  *":$_lyapet_venv/bin:"*) ;;
  *) export PATH="$_lyapet_venv/bin${PATH:+:$PATH}" ;;
esac
case ":${AMENT_PREFIX_PATH:-}:" in
  *":$_lyapet_venv:"*) ;;
  *) export AMENT_PREFIX_PATH="$_lyapet_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
esac
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
export ROS_DISTRO="${ROS_DISTRO:-jazzy}" ROS_VERSION="${ROS_VERSION:-2}"
export ROS_PYTHON_VERSION="${ROS_PYTHON_VERSION:-3}"
unset _lyapet_root _lyapet_venv
