"""The task-state prompt: `<coords>0.40</coords><task>put the block back</task>`.

The coordinate is written with two decimals and read by the VLA's own tokenizer like any other
text. The variant without a coordinate (the paper's visual-only ablation) is `<task>...</task>`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

_PROMPT = re.compile(
    r"^(?:<coords>(?P<coords>\d\.\d\d)</coords>)?<task>(?P<task>.*)</task>$", re.DOTALL
)


@dataclass(frozen=True)
class Prompt:
    instruction: str
    coordinate: float | None  # None: no coordinate in the prompt


def format_coordinate(p: float) -> str:
    """rho(p): the coordinate as a normalized two-decimal string, e.g. 0.4 -> "0.40"."""
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"coordinate must be in [0, 1], got {p}")
    return f"{p:.2f}"


def build_prompt(instruction: str, coordinate: float | None) -> str:
    if "<task>" in instruction or "</task>" in instruction:
        raise ValueError("instruction must not contain <task> tags")
    coords = "" if coordinate is None else f"<coords>{format_coordinate(coordinate)}</coords>"
    return f"{coords}<task>{instruction}</task>"


def parse_prompt(text: str) -> Prompt:
    match = _PROMPT.match(text)
    if match is None:
        raise ValueError(f"not a TaskAnchor prompt: {text!r}")
    coords = match.group("coords")
    return Prompt(
        instruction=match.group("task"), coordinate=None if coords is None else float(coords)
    )
