#!/usr/bin/env bash
# retry.sh TRIES DELAY_S COMMAND...: runs COMMAND until it succeeds, at most TRIES times,
# DELAY_S seconds apart; exits with the last failure's status.
set -uo pipefail
tries="$1"; delay="$2"; shift 2
for ((i = 1; i <= tries; i++)); do
    "$@" && exit 0
    status=$?
    if ((i < tries)); then
        echo "retry.sh: '$*' failed (exit $status), try $((i + 1)) of $tries in ${delay} s" >&2
        sleep "$delay"
    fi
done
exit "$status"
