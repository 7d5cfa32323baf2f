#!/usr/bin/env bash
# Bring the environment up to date, then run the WHOLE test suite: scripts/test.sh [pytest args...]
# setup.cfg's addopts make plain `pytest` the fast subset (-m "not slow"); -m "" here selects every test again, and a
# -m among the arguments comes later and wins (e.g. `scripts/test.sh -m "not slow"`, `scripts/test.sh -m dds`).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
bash scripts/bootstrap.sh
# shellcheck source=scripts/env.sh
source scripts/env.sh
echo "test: one DDS domain per test module in 1-101 (test/dds_domain.py), ROS_DOMAIN_ID=$ROS_DOMAIN_ID outside them, ROS_AUTOMATIC_DISCOVERY_RANGE=$ROS_AUTOMATIC_DISCOVERY_RANGE RMW_IMPLEMENTATION=$RMW_IMPLEMENTATION" >&2
SELECT=(-m "")
if [[ "${1:-}" == "--fast" ]]; then  # the fast subset: what plain pytest runs (setup.cfg's addopts)
    SELECT=()
    shift
fi
exec "$HEXAPOD_VENV/bin/python" -m pytest -q "${SELECT[@]}" test/ "$@"
