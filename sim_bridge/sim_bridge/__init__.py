"""sim_bridge: runs a driving simulator and speaks the sf-rssm ROS 2 contract (see the README's contract page)."""
