#!/usr/bin/env bash
# The instruction counts of instructions-ab.jsonl: ir_pairs.py on the base tree ($1, a worktree of the
# code before upsert_many: `git worktree add --detach /tmp/base 82ba354`) and on this checkout, SQLite
# then PostgreSQL ($MBHI_TEST_POSTGRES_URL's server), twice, the two trees side by side.
#     bash ab_instructions.sh /tmp/base > instructions-ab.jsonl
set -euo pipefail
base=$1 here=$(cd "$(dirname "$0")/../../../.." && pwd) script=$(realpath "$(dirname "$0")/ir_pairs.py")
for backend in sqlite pg sqlite pg; do
    (cd "$base" && PYTHONPATH="$base" python3 "$script" $backend 24 100) &
    (cd "$here" && python3 "$script" $backend 24 100) &
    wait
done
