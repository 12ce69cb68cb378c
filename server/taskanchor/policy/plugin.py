"""A lab's own VLA behind the server: `module:factory` -> a backbone, with a TaskAnchor adapter.

The factory takes no arguments and returns an object with the members of
`taskanchor.backbone.Backbone`. The adapter attached to it is the paper-size preset whose token
width and layout match the backbone's (`xvla`, `pi05`), else the small adapter at the
backbone's width. It starts untrained, and the policy's metadata says so, until
`taskanchor-train --policy` trains it and a checkpoint keeps it.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from taskanchor import __version__
from taskanchor.adapter import PRESETS, AdapterConfig, TaskAnchorAdapter, small
from taskanchor.backbone.interface import Backbone
from taskanchor.policy.interface import EXECUTION, CameraSpec, PolicyMetadata
from taskanchor.policy.variants import Variant
from taskanchor.policy.vla_policy import VLAPolicy

MEMBERS = ("layout", "d_b", "spec", "check_prompt", "encode_images", "sample_actions")


class PluginError(ValueError):
    pass


def load_factory(reference: str) -> Callable[[], Backbone]:
    """'package.module:function' -> the function (the module must be importable)."""
    module_name, _, name = reference.partition(":")
    if not module_name or not name:
        raise PluginError(f"--policy takes 'module:factory', got {reference!r}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise PluginError(
            f"cannot import {module_name!r} (is it on PYTHONPATH?): {error}"
        ) from error
    factory = getattr(module, name, None)
    if not callable(factory):
        raise PluginError(f"{module_name} has no callable {name!r}")
    return factory


def adapter_for(backbone: Backbone) -> AdapterConfig:
    """The preset of the backbone's width and layout, else the small adapter at its width."""
    for config in PRESETS.values():
        if (config.d_b, config.layout) == (backbone.d_b, backbone.layout):
            return config
    return small(backbone.d_b, backbone.layout)


def plugin_policy(
    reference: str,
    memory_path: str = "serving",
    device: str = "cpu",
    trained: bool = False,
    instructions: tuple[str, ...] = (),
) -> VLAPolicy:
    """The factory's backbone with an adapter: untrained, or to load a checkpoint's adapter
    into (`trained`, with the instructions it was trained on)."""
    backbone = load_factory(reference)()
    missing = [m for m in MEMBERS if not hasattr(backbone, m)]
    if missing:
        raise PluginError(f"{reference} returned a backbone without {missing} (see Backbone)")
    spec = backbone.spec
    if spec.horizon < EXECUTION["execution"]:
        raise PluginError(f"a chunk of {spec.horizon} is shorter than {EXECUTION['execution']}")
    adapter = TaskAnchorAdapter(adapter_for(backbone))
    metadata = PolicyMetadata(
        model_name=reference,
        model_version=__version__,
        variant=Variant.TASKANCHOR.value,
        trained=trained,
        description=f"{reference} with a{'' if trained else 'n untrained'} TaskAnchor adapter",
        action_dim=spec.action_dim,
        state_dim=spec.state_dim,
        prediction_horizon=spec.horizon,
        execution_horizon=EXECUTION["execution"],
        replanning_horizon=EXECUTION["replanning"],
        cameras=tuple(CameraSpec(c, spec.image_size, spec.image_size) for c in spec.cameras),
        instructions=instructions,
    )
    policy = VLAPolicy(backbone, adapter, Variant.TASKANCHOR, metadata, memory_path)
    return policy.to(device).eval()
