#!/bin/sh
# The trainer container's entrypoint: join the cluster, run the launcher, leave the cluster.
#
#   trainer-entrypoint.sh python -m a2cper_dist.launch --address ray-head:6379 ...
#
# A Ray driver attaches to a raylet on its own machine, so the container first joins the cluster
# as a zero-CPU node (no actor is placed on it). When the launcher ends (solved, budget spent, or
# SIGTERM from `docker compose stop`, which init forwards to this shell and this shell to the
# launcher), `ray stop` takes the node out of the cluster at once. Without it the node stays
# "alive" in Ray until its heartbeats time out (about 30 s), and a new trainer container, which
# Docker usually gives the same IP address, joins a cluster that still holds a ghost of itself:
# a resumed run's actors were then once not placed within the start-up timeout.
#
# A2CPER_EXTRA_ARGS: more launcher flags, split at spaces. Exits with the launcher's status
# (143 after SIGTERM).
set -f
ray start --address=ray-head:6379 --num-cpus=0 --disable-usage-stats || exit 1

# shellcheck disable=SC2086  # A2CPER_EXTRA_ARGS is split at spaces on purpose
"$@" ${A2CPER_EXTRA_ARGS:-} &
child=$!
trapped=
trap 'trapped=1; kill -TERM "$child" 2>/dev/null' TERM INT
wait "$child"
rc=$?
if [ -n "$trapped" ]; then
  # The signal interrupted `wait` (status 128+n); wait again for the launcher's own status.
  wait "$child"
  again=$?
  [ "$again" -ne 127 ] && rc=$again
fi
ray stop --grace-period 10 >/dev/null 2>&1 || echo "trainer-entrypoint: ray stop failed" >&2
exit "$rc"
