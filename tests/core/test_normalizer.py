"""core/models/normalizer.py: batch-merged running statistics equal those of all the data at once."""

import pytest
import torch

from core.models.normalizer import Normalizer
from learning_fixtures import single_thread  # noqa: F401  (fixture)

pytestmark = pytest.mark.usefixtures("single_thread")


def test_merged_statistics_equal_full_data():
    torch.manual_seed(0)
    data = torch.randn(1000, 3) * torch.tensor([1.0, 10.0, 0.01]) + torch.tensor([5.0, -2.0, 0.3])
    norm = Normalizer(3)
    for chunk in data.split(137):
        norm.update(chunk)
    torch.testing.assert_close(norm.mean, data.mean(0), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(norm.std, data.std(0, unbiased=False), rtol=1e-4, atol=1e-6)
    z = norm.normalize(data)
    torch.testing.assert_close(z.mean(0), torch.zeros(3), atol=1e-3, rtol=0)
    torch.testing.assert_close(norm.denormalize(z), data, rtol=1e-4, atol=1e-4)


def test_constant_feature_is_not_divided_by_zero():
    norm = Normalizer(2)
    norm.update(torch.tensor([[1.0, 2.0], [1.0, 4.0]]))
    assert torch.isfinite(norm.normalize(torch.tensor([[1.0, 3.0]]))).all()
