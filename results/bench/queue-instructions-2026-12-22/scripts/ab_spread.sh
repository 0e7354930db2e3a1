#!/usr/bin/env bash
# The spread/ records: twelve slots some 5.5 minutes apart, each one `mbhi bench --section server --json`
# of the base tree ($1, as in ab_instructions.sh) and one of this checkout, the order turning from slot
# to slot, on $MBHI_TEST_POSTGRES_URL's PostgreSQL server.
#     bash ab_spread.sh /tmp/base OUT_FOLDER
set -euo pipefail
base=$1 out=$(realpath "$2") here=$(cd "$(dirname "$0")/../../../.." && pwd)
bench() { (cd "$1" && PYTHONPATH="$1" python3 -c "from mbhi.cli import app; app()" bench --section server --json > "$out/bench-server-$2.json"); }
for i in $(seq 1 12); do
    date -u +%H:%M:%S >> "$out/start-times.txt"
    if [ $((i % 2)) = 1 ]; then bench "$base" base-$i; bench "$here" upsert-$i; else bench "$here" upsert-$i; bench "$base" base-$i; fi
    sleep 240
done
