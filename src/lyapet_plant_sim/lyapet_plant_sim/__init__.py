"""lyapet_plant_sim: plant models and the plant_sim node (the models are ROS-free)."""
