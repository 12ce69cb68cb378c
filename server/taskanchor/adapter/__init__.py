"""The TaskAnchor adapter (docs/method.md section 2): CA-TTT blocks, memory, coordinate head,
prompt."""

from taskanchor.adapter.config import (
    PRESETS,
    AdapterConfig,
    CounterConfig,
    VisualLayout,
    preset,
    small,
)
from taskanchor.adapter.counter import MilestoneCounter
from taskanchor.adapter.memory import (
    CounterState,
    HistoryBatch,
    MemoryBank,
    RunningSums,
    SumsBatch,
)
from taskanchor.adapter.model import AdapterOutput, Memory, TaskAnchorAdapter
from taskanchor.adapter.params import parameter_table
from taskanchor.adapter.prompt import Prompt, build_prompt, format_coordinate, parse_prompt

__all__ = [
    "PRESETS",
    "AdapterConfig",
    "AdapterOutput",
    "CounterConfig",
    "CounterState",
    "HistoryBatch",
    "Memory",
    "MemoryBank",
    "MilestoneCounter",
    "Prompt",
    "RunningSums",
    "SumsBatch",
    "TaskAnchorAdapter",
    "VisualLayout",
    "build_prompt",
    "format_coordinate",
    "parameter_table",
    "parse_prompt",
    "preset",
    "small",
]
