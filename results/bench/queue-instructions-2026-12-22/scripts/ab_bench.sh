#!/usr/bin/env bash
# The bench-server-*.json records: `mbhi bench --section server --json` of the base tree ($1, as in
# ab_instructions.sh) and of this checkout in the order base, this, this, base, twice (ABBA), all on
# $MBHI_TEST_POSTGRES_URL's PostgreSQL server.
#     bash ab_bench.sh /tmp/base OUT_FOLDER
set -euo pipefail
base=$1 out=$(realpath "$2") here=$(cd "$(dirname "$0")/../../../.." && pwd)
bench() { (cd "$1" && PYTHONPATH="$1" python3 -c "from mbhi.cli import app; app()" bench --section server --json > "$out/bench-server-$2.json"); }
for round in 1 3; do
    bench "$base" base-$round; bench "$here" upsert-$round; bench "$here" upsert-$((round + 1)); bench "$base" base-$((round + 1))
done
