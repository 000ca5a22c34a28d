#!/usr/bin/env bash
# Runs a command with every ROS process kept on this machine: a private network namespace that has
# only loopback, localhost-only DDS discovery, and a ROS_DOMAIN_ID of its own (see docs/ENVIRONMENT
# notes in README). Usage: scripts/ros_sandbox.sh <command> [args...]
set -euo pipefail
if [ "$#" -eq 0 ]; then
  echo "usage: $0 <command> [args...]" >&2
  exit 2
fi
domain=${ROS_DOMAIN_ID:-$(( ($$ % 100) + 1 ))}
if [ "${TRPL_IN_SANDBOX:-0}" = "1" ]; then
  exec "$@"
fi
if ! unshare -n true 2>/dev/null; then
  echo "ros_sandbox: cannot create a network namespace (needs root or user namespaces);" \
       "run as root, or set TRPL_IN_SANDBOX=1 if you already isolated DDS yourself" >&2
  exit 2
fi
exec unshare -n bash -c '
  ip link set lo up
  export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID='"$domain"' TRPL_IN_SANDBOX=1
  exec "$@"' ros_sandbox "$@"
