import pytest

from taskanchor.adapter import Prompt, build_prompt, format_coordinate, parse_prompt


def test_prompt_has_the_papers_form():
    assert (
        build_prompt("put the block back", 0.4)
        == "<coords>0.40</coords><task>put the block back</task>"
    )
    assert build_prompt("lift", None) == "<task>lift</task>"


@pytest.mark.parametrize(
    "p, text", [(0.0, "0.00"), (0.125, "0.12"), (0.8333, "0.83"), (1.0, "1.00")]
)
def test_coordinate_is_written_with_two_decimals(p, text):
    assert format_coordinate(p) == text


@pytest.mark.parametrize("coordinate", [0.0, 0.25, 0.5, 0.83, None])
def test_parse_inverts_build(coordinate):
    assert parse_prompt(build_prompt("swap the blocks", coordinate)) == Prompt(
        "swap the blocks", coordinate
    )


@pytest.mark.parametrize(
    "text", ["swap", "<coords>0.4</coords><task>x</task>", "<task>x", "<coords>0.40</coords>"]
)
def test_malformed_prompts_are_refused(text):
    with pytest.raises(ValueError, match="not a TaskAnchor prompt"):
        parse_prompt(text)


def test_out_of_range_coordinates_and_nested_tags_are_refused():
    with pytest.raises(ValueError, match="in \\[0, 1\\]"):
        format_coordinate(1.5)
    with pytest.raises(ValueError, match="must not contain"):
        build_prompt("<task>x</task>", 0.1)
