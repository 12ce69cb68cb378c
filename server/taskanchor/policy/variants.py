"""The four policies the paper compares: which parts of the adapter reach the VLA."""

from __future__ import annotations

from enum import StrEnum


class Variant(StrEnum):
    REACTIVE = "reactive"  # the VLA alone: present observation and instruction only
    TASKANCHOR = "taskanchor"  # visual residual X~ and the coordinate in the prompt
    COORD_ONLY = "coord-only"  # the coordinate in the prompt, X unchanged
    VISUAL_ONLY = "visual-only"  # the visual residual, no coordinate in the prompt

    @property
    def uses_adapter(self) -> bool:
        return self is not Variant.REACTIVE

    @property
    def uses_residual(self) -> bool:
        return self in (Variant.TASKANCHOR, Variant.VISUAL_ONLY)

    @property
    def uses_coordinate(self) -> bool:
        return self in (Variant.TASKANCHOR, Variant.COORD_ONLY)
