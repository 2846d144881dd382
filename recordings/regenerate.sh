#!/usr/bin/env bash
# Regenerate the golden recordings after an intentional change of an algorithm or of the
# recording format.  Each is a short in-process run (the runs end by time-out: exit code 1).
set -uo pipefail
cd "$(dirname "$0")/.."
FLOWFORM=${FLOWFORM:-.venv/bin/flowform}
run() {
  "$FLOWFORM" run "$@" --bus none --quiet
  code=$?
  if [ "$code" -gt 1 ]; then echo "regenerate: 'flowform run $*' failed ($code)" >&2; exit "$code"; fi
}
run scenarios/paper.yaml --duration 5 --out recordings/paper-5s.mcap --force
run scenarios/paper.yaml --duration 2 --followers 9 --out recordings/cascade10-2s.mcap --force
run scenarios/walls.yaml --duration 5 --out recordings/walls-5s.mcap --force
ls -l recordings/*.mcap
