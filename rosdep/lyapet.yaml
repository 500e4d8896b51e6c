# rosdep keys lyapet's package.xml files use that the public rosdistro does not define
# (checked against ros/rosdistro's rosdep/python.yaml): add this file as a rosdep source,
#   echo "yaml file://$PWD/rosdep/lyapet.yaml" | sudo tee /etc/ros/rosdep/sources.list.d/50-lyapet.list
#   rosdep update && rosdep install --from-paths src --ignore-src -y
python3-threadpoolctl:
  debian: [python3-threadpoolctl]
  ubuntu: [python3-threadpoolctl]
python3-mcap-pip:
  debian:
    pip:
      packages: [mcap]
  ubuntu:
    pip:
      packages: [mcap]
python3-control-pip:
  debian:
    pip:
      packages: [control]
  ubuntu:
    pip:
      packages: [control]
