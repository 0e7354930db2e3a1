"""Tests of core/models/blocker.py: the Blocker ensemble of Eq. 7."""

import numpy as np
import pytest
import torch

from core.models.blocker import BlockerConfig, BlockerEnsemble, classification_metrics, train_blocker
from exact_puck import oracle_blocker, oracle_data


def test_blocker_trained_on_oracle_labels_catches_held_out_catastrophes():
    _, metrics = oracle_blocker()
    assert metrics.n_test_positive >= 100
    assert metrics.recall >= 0.99
    assert metrics.precision >= 0.6  # false alarms are near misses grazing the obstacle
    assert metrics.ece < 0.05 and metrics.brier < 0.02
    # at the look-ahead's threshold (0.96) fewer catastrophes and far fewer safe rows are flagged
    assert metrics.operating_threshold == 0.96
    assert 0.5 < metrics.operating_recall <= metrics.recall
    assert metrics.operating_false_alarm_rate < 0.01
    assert metrics.n_train + metrics.n_test == len(oracle_data()["c"])


def test_blocker_members_differ_and_output_probabilities():
    blocker, _ = oracle_blocker()
    data = oracle_data()
    s, a, s_next = (torch.as_tensor(data[k][:256]) for k in ("s", "a", "s_next"))
    with torch.inference_mode():
        per_member = blocker(s, a, s_next)
    assert per_member.shape == (blocker.n_members, 256)
    assert bool(((per_member >= 0) & (per_member <= 1)).all())
    assert not torch.allclose(per_member[0], per_member[1])  # own bootstrap, own initialisation
    torch.testing.assert_close(blocker.prob(s, a, s_next), per_member.mean(0))


def test_save_load_round_trip(tmp_path):
    blocker, _ = oracle_blocker()
    path = tmp_path / "blocker.pt"
    blocker.save(path)
    loaded = BlockerEnsemble.load(path)
    assert loaded.config == blocker.config
    data = oracle_data()
    s, a, s_next = (torch.as_tensor(data[k][:512]) for k in ("s", "a", "s_next"))
    with torch.inference_mode():
        torch.testing.assert_close(loaded(s, a, s_next), blocker(s, a, s_next))
    torch.testing.assert_close(loaded.input_mean, blocker.input_mean)


def test_load_rejects_missing_and_foreign_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="no Blocker file"):
        BlockerEnsemble.load(tmp_path / "absent.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a Blocker file"):
        BlockerEnsemble.load(tmp_path / "other.pt")


def _toy(n=200, positives=20):
    rng = np.random.default_rng(0)
    c = np.zeros(n, bool)
    c[:positives] = True
    return {"s": rng.normal(size=(n, 3)).astype(np.float32), "a": rng.normal(size=(n, 1)).astype(np.float32),
            "s_next": rng.normal(size=(n, 3)).astype(np.float32), "c": c}


def test_bad_inputs_give_clear_errors():
    quick = BlockerConfig(steps=1, hidden=8, n_layers=1)
    with pytest.raises(ValueError, match="at least 2 labelled catastrophes"):
        train_blocker(_toy(positives=0), quick)
    with pytest.raises(ValueError, match=r"at least 3 labelled catastrophes .* calibrate"):  # before training
        train_blocker(_toy(positives=2), quick.model_copy(update={"target_recall": 0.9, "steps": 10**9}))
    with pytest.raises(ValueError, match="empty"):
        train_blocker({k: v[:0] for k, v in _toy().items()}, quick)
    with pytest.raises(ValueError, match="lacks key"):
        train_blocker({k: v for k, v in _toy().items() if k != "c"}, quick)
    bad = _toy()
    bad["a"] = bad["a"][:50]
    with pytest.raises(ValueError, match="'a' has 50 rows"):
        train_blocker(bad, quick)
    blocker, _ = train_blocker(_toy(), quick)
    with pytest.raises(ValueError, match="width 3"):
        blocker(torch.zeros(4, 5), torch.zeros(4, 1), torch.zeros(4, 3))
    with pytest.raises(ValueError):
        BlockerConfig(n_members=0)


def test_classification_metrics_on_known_scores():
    prob = np.array([0.9, 0.8, 0.2, 0.6, 0.1])
    labels = np.array([True, True, True, False, False])
    m = classification_metrics(prob, labels, threshold=0.5)
    assert m["precision"] == pytest.approx(2 / 3) and m["recall"] == pytest.approx(2 / 3)
    assert m["brier"] == pytest.approx(np.mean((prob - labels) ** 2))
    assert classification_metrics(np.array([1.0, 0.0]), np.array([True, False]), 0.5)["ece"] == 0.0


def test_target_recall_recalibrates_an_underconfident_blocker_at_the_operating_threshold(tmp_path):
    """A short training ranks the catastrophes well but puts none at 0.99; the recalibrated Blocker puts
    about the target share there, on held-out data it was not calibrated on, for more false alarms."""
    from core.models.blocker import shift_to_recall

    rng = np.random.default_rng(0)
    s = rng.uniform(0, 1, (20_000, 2)).astype(np.float32)
    s_next = s + rng.normal(0, 0.01, s.shape).astype(np.float32)
    data = dict(s=s, a=np.zeros((len(s), 1), np.float32), s_next=s_next, c=s_next[:, 0] > 0.9)
    config = dict(hidden=32, n_layers=2, steps=300, operating_threshold=0.99)
    _, plain = train_blocker(data, BlockerConfig(**config))
    model, calibrated = train_blocker(data, BlockerConfig(**config, target_recall=0.98))
    assert plain.logit_shift == 0.0 and plain.operating_recall < 0.5 and plain.recall > 0.98
    assert calibrated.logit_shift > 0 and calibrated.operating_recall > 0.93
    assert calibrated.operating_false_alarm_rate > plain.operating_false_alarm_rate

    positive = data["c"]
    s_t, a_t, s2_t = (torch.as_tensor(data[k][positive]) for k in ("s", "a", "s_next"))

    def recall_at_099() -> float:
        with torch.inference_mode():
            return float((model.prob(s_t, a_t, s2_t) >= 0.99).float().mean())

    before = recall_at_099()
    shift = shift_to_recall(model, s_t, a_t, s2_t, 0.99, min(1.0, before + 0.01))
    assert shift > 0 and recall_at_099() >= before + 0.01  # the least shift that reaches the target
    with torch.no_grad():
        model.net.net[-1].bias.sub_(1e-3)
    assert recall_at_099() < before + 0.01
    with pytest.raises(ValueError, match="target_recall"):
        BlockerConfig(target_recall=1.0)
    model.save(tmp_path / "calibrated.pt")
    assert BlockerEnsemble.load(tmp_path / "calibrated.pt").config.target_recall == 0.98
    BlockerEnsemble(2, 1, BlockerConfig()).save(tmp_path / "plain.pt")  # unset: left out of the file
    assert "target_recall" not in torch.load(tmp_path / "plain.pt", weights_only=True)["config"]
