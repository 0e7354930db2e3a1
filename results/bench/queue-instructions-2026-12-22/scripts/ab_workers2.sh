#!/usr/bin/env bash
# workers2-ab.jsonl: workers2_p95.py on the base tree ($1, as in ab_instructions.sh) and on this
# checkout, ABBA five times, on $MBHI_TEST_POSTGRES_URL's PostgreSQL server.
#     bash ab_workers2.sh /tmp/base > workers2-ab.jsonl
set -euo pipefail
base=$1 here=$(cd "$(dirname "$0")/../../../.." && pwd) script=$(realpath "$(dirname "$0")/workers2_p95.py")
one() { (cd "$1" && PYTHONPATH="$1" python3 "$script" 60); }
for i in 1 2 3 4 5; do one "$base"; one "$here"; one "$here"; one "$base"; done
