"""Two groups of MBHI runs of one configuration (by default compiled against eager training updates): the
catastrophes after the random frames per seed, a binomial test of equal rates (the first group's share
of all such events against its share of the runs, the runs being equally long) and permutation tests of
the per-seed means of those counts and of the final return and success (the last 20 episodes, as
``mbhi compare``'s tables).

    python results/bench/aot-results-2026-12-22/scripts/catastrophe_test.py \
        'results/PuckWorld-H/mbhi-aot-*' 'results/PuckWorld-H/mbhi-eager-*' [NAME_1 NAME_2]
"""
import csv
import glob
import gzip
import io
import json
import sys
from pathlib import Path

import numpy as np
from scipy import stats


def after_random_frames(run: Path) -> int:
    """Catastrophes recorded in ``catastrophes.jsonl(.gz)`` after the run's random frames."""
    frames = json.loads((run / "config.json").read_text())["hyperparams"]["random_frames"]
    path = run / "catastrophes.jsonl.gz"
    lines = gzip.open(path, "rt").read().splitlines() if path.exists() else (run / "catastrophes.jsonl").read_text().splitlines()
    return sum(json.loads(line)["run_step"] > frames for line in lines if line.strip())


def final(run: Path) -> tuple[float, float]:
    """Mean return and success over the run's last 20 episodes (``metrics.csv(.gz)``)."""
    path = run / "metrics.csv.gz"
    text = gzip.open(path, "rt").read() if path.exists() else (run / "metrics.csv").read_text()
    last = list(csv.DictReader(io.StringIO(text)))[-20:]
    return float(np.mean([float(r["return"]) for r in last])), float(np.mean([float(r["success"]) for r in last]))


def per_seed(pattern: str, measure) -> dict[int, object]:
    runs = [Path(p) for p in glob.glob(pattern)]
    return dict(sorted((json.loads((r / "config.json").read_text())["seed"], measure(r)) for r in runs))


def mean_difference_p(a: np.ndarray, b: np.ndarray) -> float:
    test = stats.permutation_test((a, b), lambda x, y: x.mean() - y.mean(), n_resamples=100_000,
                                  rng=np.random.default_rng(0))
    return round(float(test.pvalue), 3)


def main(first_pattern: str, second_pattern: str, names: tuple[str, str] = ("compiled", "eager")) -> None:
    """The two groups of runs (glob patterns), named ``names`` in the output."""
    first, second = per_seed(first_pattern, after_random_frames), per_seed(second_pattern, after_random_frames)
    a, b = np.array(list(first.values())), np.array(list(second.values()))
    binomial = stats.binomtest(int(a.sum()), int(a.sum() + b.sum()), len(a) / (len(a) + len(b)))
    out = {
        names[0]: {"per_seed": first, "total": int(a.sum()), "mean": round(float(a.mean()), 2)},
        names[1]: {"per_seed": second, "total": int(b.sum()), "mean": round(float(b.mean()), 2)},
        "binomial_p": round(float(binomial.pvalue), 3),
        "permutation_p_mean_difference": mean_difference_p(a, b),
    }
    finals = [np.array(list(per_seed(pattern, final).values())) for pattern in (first_pattern, second_pattern)]
    for column, name in enumerate(("final_return", "final_success")):
        x, y = finals[0][:, column], finals[1][:, column]
        out[name] = {names[0]: round(float(x.mean()), 3), names[1]: round(float(y.mean()), 3),
                     "permutation_p": mean_difference_p(x, y)}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main(*sys.argv[1:3], *([tuple(sys.argv[3:5])] if len(sys.argv) > 4 else []))
