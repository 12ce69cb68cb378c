"""The optimisation loop's weight average: the plain recurrence, and the weights it leaves."""

from __future__ import annotations

import torch
from torch import nn

from taskanchor_train.loop import WeightAverage


def test_the_average_follows_the_plain_recurrence_with_its_ramped_decay():
    params = [nn.Parameter(torch.randn(3, 2)), nn.Parameter(torch.randn(4))]
    average = WeightAverage(params, decay=0.9)
    expected = [p.detach().clone() for p in params]
    for t in range(30):
        with torch.no_grad():
            for p in params:
                p.add_(torch.randn_like(p))
        average.update(params)
        decay = min(0.9, (1 + t) / (10 + t))
        moved = zip(expected, params, strict=True)
        expected = [decay * e + (1 - decay) * p.detach() for e, p in moved]
    for got, want in zip(average.averages, expected, strict=True):
        torch.testing.assert_close(got, want)

    average.copy_to(params)
    assert all(torch.equal(p.detach(), e) for p, e in zip(params, average.averages, strict=True))
    assert int(average.updates) == 30


def test_the_average_round_trips_through_its_state_dict():
    params = [nn.Parameter(torch.randn(5))]
    average = WeightAverage(params, decay=0.99)
    with torch.no_grad():
        params[0].add_(1.0)
    average.update(params)
    restored = WeightAverage([nn.Parameter(torch.zeros(5))], decay=0.99)
    restored.load_state_dict(average.state_dict())
    assert int(restored.updates) == 1
    assert torch.equal(restored.averages[0], average.averages[0])
