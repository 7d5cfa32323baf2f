# shellcheck shell=bash
# Source me (bash or zsh): `source scripts/env.sh`. The one place that sets the ROS environment of this project.
# DDS stays on this machine: discovery is limited to localhost, and runs pick their own ROS_DOMAIN_ID
# (default 42; export another one first to keep concurrent runs apart).
if [ -n "${BASH_SOURCE[0]:-}" ]; then
    _hexapod_env_src="${BASH_SOURCE[0]}"
elif [ -n "${ZSH_VERSION:-}" ]; then
    # shellcheck disable=SC2296
    _hexapod_env_src="${(%):-%x}"
else
    _hexapod_env_src="$0"
fi
HEXAPOD_ROOT="$(cd "$(dirname "$_hexapod_env_src")/.." && pwd)"
unset _hexapod_env_src
export HEXAPOD_ROOT
export HEXAPOD_VENV="$HEXAPOD_ROOT/.venv"

export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-42}"
export AMENT_PREFIX_PATH="$HEXAPOD_VENV"
export RMW_IMPLEMENTATION=rmw_fastrtps_cpp

case ":$PATH:" in
    *":$HEXAPOD_VENV/bin:"*) ;;
    *) export PATH="$HEXAPOD_VENV/bin:$PATH" ;;
esac
