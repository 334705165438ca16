# Sourced by the run and test scripts: keep every ROS process on loopback, in a domain of its own.
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
  # 1..100 from the PID: two runs on one machine rarely share a domain; the orchestrator
  # gives every experiment a fresh one anyway.
  export ROS_DOMAIN_ID=$(( ($$ % 100) + 1 ))
fi
export PYTHONUNBUFFERED=1
export MPLBACKEND=Agg
