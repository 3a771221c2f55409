#!/usr/bin/env bash
# Roles, with the same `ray start` commands as tests/orchestrator/test_cluster.py:
#   head         ray start --head --port=6379 --num-cpus=$RAY_CPUS --block
#   worker       ray start --address=$RAY_HEAD --num-cpus=$RAY_CPUS --block
#   coordinator  minsub-orch launch --address $RAY_HEAD ... (arguments after the role are passed on)
set -euo pipefail
role="${1:-coordinator}"
shift || true
cpus="${RAY_CPUS:-$(nproc)}"
case "$role" in
  head)
    exec ray start --head --port=6379 --num-cpus="$cpus" --include-dashboard=false \
      --disable-usage-stats --block "$@"
    ;;
  worker)
    exec ray start --address="${RAY_HEAD:?set RAY_HEAD=host:6379}" --num-cpus="$cpus" \
      --disable-usage-stats --block "$@"
    ;;
  coordinator)
    exec minsub-orch launch --address "${RAY_HEAD:?set RAY_HEAD=host:6379}" "$@"
    ;;
  *)
    exec minsub-orch "$role" "$@"
    ;;
esac
