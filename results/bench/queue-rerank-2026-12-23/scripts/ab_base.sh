#!/bin/sh
# The queue-rerank bench on the code before the re-rank's fix (72bc541) and on this tree, at N transitions
# (default 200,000), in the order base, fixed: ab-N.jsonl, one line each. Run from the repository root:
#   sh results/bench/queue-rerank-2026-12-23/scripts/ab_base.sh 200000
# Before migration 0009 a Blocker had no ranked_at: the queue ranked by it as soon as its row existed, and
# its job's end (score_all done) is when every transition was scored, which the base run reports as ranked_at.
set -e
N=${1:-200000}
BASE=$(mktemp -d /tmp/rerank-base-XXXX)
OUT=results/bench/queue-rerank-2026-12-23/ab-$N.jsonl
git archive 72bc541 | tar -x -C "$BASE"
cp benchmarks/queue_rerank.py benchmarks/overseers.py benchmarks/server.py "$BASE/benchmarks/"
python - "$BASE/benchmarks/queue_rerank.py" <<'PY'
import sys
path = sys.argv[1]
text = open(path).read()
old = '    if blocker["ranked_at"] is None:'
assert old in text
open(path, "w").write(text.replace(old, '    blocker["ranked_at"] = job["finished_at"]  # base: no ranked_at\n' + old))
PY
run() {  # $1: the tree, $2: its name
    (cd "$1" && PYTHONPATH="$1" nice -n 10 python -c "
import json, benchmarks.queue_rerank as q
q.N_TRANSITIONS = $N
print(json.dumps({'code': '$2', **q.figures()}))") >> "$OUT"
}
unset MBHI_TEST_POSTGRES_URL
run "$BASE" base
run "$PWD" fixed
rm -rf "$BASE"
