#!/usr/bin/env bash
# Roles, with the same `ray start` commands as tests/orchestrator/test_cluster.py:
#   head         ray get-auth-token --generate (once), then
#                ray start --head --port=6379 --num-cpus=$RAY_CPUS --block
#   worker       ray start --address=$RAY_HEAD --num-cpus=$RAY_CPUS --block
#   coordinator  minsub-orch launch --address $RAY_HEAD ... (arguments after the role are passed on)
#   any other    minsub-orch ROLE ... (`resume 1`, `sweep FILE`, `status 1`): on the cluster at
#                $RAY_HEAD too, through RAY_ADDRESS, which `--address` reads (a RAY_ADDRESS of
#                your own wins)
# Arguments after head or worker go to `ray start` (a repeated option takes the later value).
# tests/test_docker.py runs every role on loopback, with stand-ins for `ray` and `minsub-orch`
# and with the real ones.
set -euo pipefail
role="${1:-coordinator}"
shift || true
cpus="${RAY_CPUS:-$(nproc)}"
case "$role" in
  head)
    # Ray 2.61 requires a token on every cluster: the head makes one in ~/.ray/auth_token the
    # first time (compose shares that folder with the workers and the coordinator), unless
    # RAY_AUTH_TOKEN or RAY_AUTH_TOKEN_PATH names one or RAY_AUTH_MODE=disabled. Its stdout is
    # the token itself: not for the container's log.
    if [[ "${RAY_AUTH_MODE:-token}" != "disabled" ]]; then
      ray get-auth-token --generate >/dev/null
    fi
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
    if [[ -n "${RAY_HEAD:-}" && -z "${RAY_ADDRESS:-}" ]]; then
      export RAY_ADDRESS="$RAY_HEAD"
    fi
    exec minsub-orch "$role" "$@"
    ;;
esac
