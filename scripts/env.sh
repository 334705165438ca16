# Sourced by the run and test scripts (and by people: `source scripts/env.sh`): every ROS
# process on loopback only, in a domain of its own.
#
# Always ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (the project's rule 1) plus the Fast DDS
# profile src/rig_bus/rig_bus/fastdds_loopback.xml (UDPv4 on 127.0.0.1 and shared memory):
# the RTPS listening ports are on 127.0.0.1 only; rmw_fastrtps's own UDP transport, appended
# under LOCALHOST, still opens send sockets on every interface (docs/security.md says what
# that allows). This is set whatever was set before.
#
# Multi-host mode, opened on purpose: HOGAN_DDS_INTERFACES=<this machine's address(es) on the
# link to the other machines, comma-separated> and ROS_STATIC_PEERS=<the other machines'
# addresses, ';'-separated> before sourcing; the profile is generated for exactly those
# addresses (plus loopback), discovery is unicast to the peers (LOCALHOST: no multicast).
# docs/multihost.md says what is then reachable and from where.
_hogan_here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# The variables come from rig_bus.dds (the one place that knows the profiles).
if ! _hogan_exports="$("$_hogan_here/.venv/bin/python" -m rig_bus.dds env --interfaces "${HOGAN_DDS_INTERFACES:-}" \
      --peers "${ROS_STATIC_PEERS:-}" --out-dir "$_hogan_here/.venv/hogan-dds")"; then
  echo "env.sh: the DDS environment could not be made (run scripts/setup.sh first?); nothing changed" >&2
  unset _hogan_here _hogan_exports
  return 1 2>/dev/null || exit 1
fi
eval "$_hogan_exports"
unset _hogan_exports
unset _hogan_here
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
  # 1..100 from the PID: two runs on one machine rarely share a domain; the orchestrator
  # gives every experiment a fresh one anyway.
  export ROS_DOMAIN_ID=$(( ($$ % 100) + 1 ))
fi
export PYTHONUNBUFFERED=1
export MPLBACKEND=Agg
