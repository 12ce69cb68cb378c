import pytest
import torch

from taskanchor.adapter import AdapterConfig, TaskAnchorAdapter, VisualLayout


def _small_config(**overrides) -> AdapterConfig:
    """The paper's adapter at toy size: same code paths, fast enough for 200-step episodes."""
    fields = dict(
        d_b=24,
        layout=VisualLayout(num_views=2, grid=6, global_token=True),
        width=32,
        depth=3,
        heads=4,
        history_grid=4,
    )
    fields.update(overrides)
    return AdapterConfig(**fields)


def _make_adapter(config: AdapterConfig, dtype: torch.dtype, seed: int = 0) -> TaskAnchorAdapter:
    torch.manual_seed(seed)
    adapter = TaskAnchorAdapter(config).to(dtype)
    # P_out starts at zero; give it weights so dX carries the memory's effect in the tests.
    torch.nn.init.normal_(adapter.P_out.weight, std=0.1)
    return adapter.eval()


@pytest.fixture
def small_config():
    return _small_config


@pytest.fixture
def make_adapter():
    return _make_adapter


@pytest.fixture
def config() -> AdapterConfig:
    return _small_config()
