"""Running an experiment: the orchestrator, scenarios, package configs, the ROS environment, network namespaces."""
