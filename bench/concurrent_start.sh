#!/usr/bin/env bash
# Diagnostic (not a test): ROUNDS rounds of two `amps up --connect` sessions started at once on one
# `amps router`; prints STUCK for a session that has not finished after 8 s and dumps its services'
# Python stacks (py-spy, if installed) to /tmp/stuck_<session>.txt. Main with the niced recorder
# and services that wait for it: 0 of 48 stuck here; the backed-out low-latency transport change of
# issue #3 (services' own input threads): about 4 of 24.
#     bash bench/concurrent_start.sh [ROUNDS]
set -u
cd "$(dirname "$0")/.."
ROUNDS=${1:-12}
for i in $(seq 1 "$ROUNDS"); do
  port=$((8400 + i))
  .venv/bin/amps router --listen tcp/127.0.0.1:$port > /dev/null 2>&1 &
  router=$!
  sleep 0.5
  for sid in left right; do
    timeout 40 .venv/bin/amps up --connect tcp/127.0.0.1:$port --session $sid$i --episodes 10 \
      --record /tmp/$sid$i.mcap --timeout 30 > /tmp/concurrent_$sid$i.log 2>&1 &
  done
  sleep 8
  for sid in left right; do
    if ! grep -q "steps/s" /tmp/concurrent_$sid$i.log; then
      echo "STUCK $sid$i"
      for p in $(pgrep -f "service .*--session $sid$i "); do
        command -v py-spy > /dev/null && py-spy dump --pid "$p"
      done > /tmp/stuck_$sid$i.txt 2>&1
    fi
  done
  wait $(jobs -p | grep -v "^$router$") 2> /dev/null
  kill $router; wait
done
echo "done: $ROUNDS rounds"
