"""The lab's foundation, imported by every other layer: the node packages' parameters and specs as the lab
sees them (nodeparams) and the ROS environment of the processes it starts (rosenv: loopback DDS, domains)."""
