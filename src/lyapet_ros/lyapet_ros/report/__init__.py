"""Output for people (ROS-free): text summaries, wire tables, plots, strategy comparisons
and parameter documentation."""
