"""The adapter's parameter table, grouped like the paper's "Trainable parameter composition".

The paper names four rows: the CA-TTT blocks, the input projection P_in, the output projection
P_out (weight and bias only: with its LayerNorm the row would round to 1.052M, not 1.051M) and a
"coordinate branch" of 0.007M that, by subtraction, holds every parameter outside the other three
rows (7,170 for d_b = 2048). We fill it with:

    coordinate query q_p                        512
    LayerNorm before the coordinate head       1,024
    W_p, b_p                                     513
    LayerNorm before P_out                     1,024   (named by the paper, counted in this row)
    view embedding, 8 views x 512              4,096   (not named by the paper, see below)
    inner step size eta                            1   (not named by the paper, see below)

The two unnamed pieces: P_in is shared by current and memory tokens and the memory comes from the
main camera only, so a learned per-view embedding on the current tokens tells every block which
tokens belong to the camera the memory describes; 8 rows cover every rig we know of. eta is
learned (one scalar for all blocks) instead of hand-tuned, the usual choice in TTT layers.
"""

from __future__ import annotations

from torch import nn

COMPONENTS = ("blocks", "input_projection", "output_projection", "coordinate_branch")

_DETAIL = {
    "q_p": "coordinate_query",
    "norm_p": "coordinate_norm",
    "W_p": "coordinate_head",
    "norm_out": "output_norm",
    "view_embedding": "view_embedding",
    "eta": "inner_step_size",
}


def _component(name: str) -> str:
    top = name.split(".", 1)[0]
    if top == "blocks":
        return "blocks"
    if top == "P_in":
        return "input_projection"
    if top == "P_out":
        return "output_projection"
    return "coordinate_branch"


def parameter_table(adapter: nn.Module) -> dict[str, object]:
    """{"total", "components": {row: count}, "coordinate_branch_detail": {part: count}}"""
    components = dict.fromkeys(COMPONENTS, 0)
    detail: dict[str, int] = {}
    for name, parameter in adapter.named_parameters():
        n = parameter.numel()
        row = _component(name)
        components[row] += n
        if row == "coordinate_branch":
            part = _DETAIL[name.split(".", 1)[0]]
            detail[part] = detail.get(part, 0) + n
    return {
        "total": sum(components.values()),
        "components": components,
        "coordinate_branch_detail": detail,
    }
