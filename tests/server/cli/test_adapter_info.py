import json
import subprocess
import sys

import pytest

PAPER_TABLE = {  # the paper's "Trainable parameter composition", in millions
    "xvla": {
        "blocks": 25.743,
        "input_projection": 1.049,
        "output_projection": 1.051,
        "coordinate_branch": 0.007,
    },
    "pi05": {
        "blocks": 25.743,
        "input_projection": 0.590,
        "output_projection": 0.591,
        "coordinate_branch": 0.007,
    },
}


def adapter_info(*args: str) -> str:
    command = [sys.executable, "-m", "taskanchor.cli", "adapter-info", *args]
    return subprocess.run(command, check=True, capture_output=True, text=True).stdout


@pytest.mark.parametrize("preset", ["xvla", "pi05"])
def test_json_matches_the_papers_table(preset):
    table = json.loads(adapter_info("--preset", preset, "--json"))
    for component, millions in PAPER_TABLE[preset].items():
        assert round(table["components"][component] / 1e6, 3) == millions, component
    assert table["total"] == sum(table["components"].values())
    assert (
        sum(table["coordinate_branch_detail"].values()) == table["components"]["coordinate_branch"]
    )
    if preset == "xvla":
        assert table["total"] == 27_850_242
    else:
        assert abs(table["total"] - 26_931_841) <= 1


def test_table_output_names_every_row():
    text = adapter_info("--preset", "pi05")
    for row in (
        "8 x CA-TTT block",
        "Input projection",
        "Output projection",
        "Coordinate branch",
        "Total",
    ):
        assert row in text
