"""Policy checkpoints: `config.json` plus `model.safetensors` in one folder. Never pickle.

A checkpoint of a lab's own backbone (`taskanchor serve --policy module:factory`) names the
factory in `policy` instead of a `backbone` config, and holds only what training changed: the
adapter and the normalisation; the factory brings the backbone's weights.

The shipped checkpoints live in `taskanchor/checkpoints/NAME/` and load by their name: `default`,
the multi-task default policy, and `lift-three-times`, the one-task policy of the gate
(docs/experiments.md). Until a trained default is committed, `load_policy("default")` builds a
randomly initialised model of the same architecture and says so in its metadata
(`trained: false`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from taskanchor import __version__
from taskanchor.adapter import AdapterConfig, TaskAnchorAdapter, small
from taskanchor.backbone import BackboneConfig, SmallVLA
from taskanchor.policy.interface import EXECUTION, CameraSpec, PolicyMetadata
from taskanchor.policy.plugin import plugin_policy
from taskanchor.policy.routed import RoutedPolicy, is_policy_set, read_policy_set
from taskanchor.policy.variants import Variant
from taskanchor.policy.vla_policy import VLAPolicy

FORMAT = "taskanchor-policy"
FORMAT_VERSION = 1
CONFIG_FILE, WEIGHTS_FILE = "config.json", "model.safetensors"
SHIPPED_DIR = Path(__file__).resolve().parent.parent / "checkpoints"
DEFAULT_DIR = SHIPPED_DIR / "default"
RANDOM_DESCRIPTION = (
    "randomly initialised TaskAnchor policy: no trained default checkpoint installed"
)


class CheckpointError(ValueError):
    pass


def small_adapter_config(backbone: BackboneConfig) -> AdapterConfig:
    """The adapter of the small policy: the paper's design at a width that trains on a CPU."""
    return small(backbone.d_b, backbone.layout)


def build_policy(
    variant: Variant,
    backbone_config: BackboneConfig,
    adapter_config: AdapterConfig | None,
    *,
    instructions: Sequence[str] = (),
    trained: bool,
    description: str,
    model_name: str = "taskanchor-small",
    memory_path: str = "serving",
    replanning: int = EXECUTION["replanning"],
) -> VLAPolicy:
    """`replanning`: control steps between two calls, all of them executed from each chunk (the
    memory keeps a frame per call, so a policy runs at the stride it was trained for)."""
    if replanning < 1:
        raise CheckpointError(f"replanning every {replanning} steps: must be >= 1")
    adapter = TaskAnchorAdapter(adapter_config) if variant.uses_adapter and adapter_config else None
    size = backbone_config.image_size
    metadata = PolicyMetadata(
        model_name=model_name,
        model_version=__version__,
        variant=variant.value,
        trained=trained,
        description=description,
        action_dim=backbone_config.action_dim,
        state_dim=backbone_config.state_dim,
        prediction_horizon=backbone_config.horizon,
        execution_horizon=replanning,
        replanning_horizon=replanning,
        cameras=tuple(CameraSpec(name, size, size) for name in backbone_config.cameras),
        instructions=tuple(instructions),
    )
    return VLAPolicy(SmallVLA(backbone_config), adapter, variant, metadata, memory_path=memory_path)


def save_checkpoint(
    policy: VLAPolicy,
    directory: Path,
    training: dict[str, Any] | None = None,
    factory: str | None = None,
) -> None:
    """`factory`: the backbone is that `module:factory`'s, and its weights are not saved."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    meta = policy.metadata
    config = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model_name": meta.model_name,
        "model_version": meta.model_version,
        "variant": policy.variant.value,
        "trained": meta.trained,
        "description": meta.description,
        "instructions": list(meta.instructions),
        "backbone": None if factory else policy.backbone.config.to_dict(),
        "policy": factory,
        "adapter": None if policy.adapter is None else policy.adapter.config.to_dict(),
        "execution": {
            "prediction": meta.prediction_horizon,
            "execution": meta.execution_horizon,
            "replanning": meta.replanning_horizon,
        },
        "training": training or {},
    }
    (directory / CONFIG_FILE).write_text(json.dumps(config, indent=2) + "\n")
    state = {
        k: v.detach().cpu().contiguous()
        for k, v in policy.state_dict().items()
        if not (factory and k.startswith("backbone."))
    }
    save_file(state, str(directory / WEIGHTS_FILE), metadata={"format": FORMAT})


def load_checkpoint(
    directory: Path,
    memory_path: str = "serving",
    device: str = "cpu",
) -> VLAPolicy:
    directory = Path(directory)
    config = read_config(directory)
    policy = _policy_of(config, memory_path)
    weights = load_file(str(directory / WEIGHTS_FILE))
    expected = {
        k: v
        for k, v in policy.state_dict().items()
        if not (config.get("policy") and k.startswith("backbone."))
    }
    missing, unexpected = expected.keys() - weights.keys(), weights.keys() - expected.keys()
    if missing or unexpected:
        raise CheckpointError(
            f"{directory}: missing {sorted(missing)[:5]}, unexpected {sorted(unexpected)[:5]}"
        )
    for key, tensor in weights.items():
        if tensor.shape != expected[key].shape:
            shapes = f"{tuple(tensor.shape)}, expected {tuple(expected[key].shape)}"
            raise CheckpointError(f"{directory}: {key} has shape {shapes}")
    policy.load_state_dict(weights, strict=not config.get("policy"))
    return policy.to(device).eval()


def _policy_of(config: dict[str, Any], memory_path: str) -> VLAPolicy:
    """The untrained policy a checkpoint's weights load into."""
    if config.get("policy"):
        instructions = tuple(config["instructions"])
        return plugin_policy(config["policy"], memory_path, trained=True, instructions=instructions)
    adapter = None if config["adapter"] is None else AdapterConfig.from_dict(config["adapter"])
    execution = config.get("execution", EXECUTION)
    if execution["execution"] != execution["replanning"]:
        raise CheckpointError(
            f"execution {execution}: every chunk's executed prefix must end at the next call"
        )
    return build_policy(
        Variant(config["variant"]),
        BackboneConfig.from_dict(config["backbone"]),
        adapter,
        instructions=config["instructions"],
        trained=config["trained"],
        description=config["description"],
        model_name=config["model_name"],
        memory_path=memory_path,
        replanning=execution["replanning"],
    )


def read_config(directory: Path) -> dict[str, Any]:
    path = Path(directory) / CONFIG_FILE
    if not path.is_file():
        raise CheckpointError(f"no {CONFIG_FILE} in {directory}: not a TaskAnchor checkpoint")
    config = json.loads(path.read_text())
    if config.get("format") != FORMAT or config.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: not a {FORMAT} v{FORMAT_VERSION} config")
    if not (Path(directory) / WEIGHTS_FILE).is_file():
        raise CheckpointError(f"no {WEIGHTS_FILE} in {directory}")
    return config


def random_default_policy(
    memory_path: str = "serving", device: str = "cpu", seed: int = 0
) -> VLAPolicy:
    """The default architecture with random weights, for a server started before training."""
    torch.manual_seed(seed)
    backbone = BackboneConfig()
    policy = build_policy(
        Variant.TASKANCHOR,
        backbone,
        small_adapter_config(backbone),
        trained=False,
        description=RANDOM_DESCRIPTION,
        memory_path=memory_path,
    )
    return policy.to(device).eval()


def load_policy(
    checkpoint: str | Path = "default",
    memory_path: str = "serving",
    device: str = "cpu",
) -> VLAPolicy | RoutedPolicy:
    """A checkpoint folder, a policy set's (routed.py: one checkpoint per instruction), or a
    shipped checkpoint's name; `"default"` gives random weights if no default is installed."""
    if str(checkpoint) == "default":
        checkpoint = DEFAULT_DIR
        if not ((DEFAULT_DIR / CONFIG_FILE).is_file() or is_policy_set(DEFAULT_DIR)):
            return random_default_policy(memory_path=memory_path, device=device)
    checkpoint = resolve_checkpoint(checkpoint)
    if is_policy_set(checkpoint):
        try:
            members = read_policy_set(checkpoint)
            policies = {n: load_checkpoint(d, memory_path, device) for n, d in members.items()}
            return RoutedPolicy(policies)
        except ValueError as error:  # CheckpointError included
            raise CheckpointError(f"{checkpoint}: {error}") from None
    return load_checkpoint(Path(checkpoint), memory_path, device)


def shipped_checkpoints() -> list[str]:
    """The names `load_policy` takes for the checkpoints installed with the package."""
    if not SHIPPED_DIR.is_dir():  # a package built without its checkpoints
        return []
    folders = sorted(p for p in SHIPPED_DIR.iterdir() if p.is_dir())
    return [p.name for p in folders if (p / CONFIG_FILE).is_file() or is_policy_set(p)]


def resolve_checkpoint(checkpoint: str | Path) -> Path:
    """A folder as given; else a shipped checkpoint's folder by its name (`default` always)."""
    if str(checkpoint) == "default":
        return DEFAULT_DIR
    path = Path(checkpoint)
    if path.exists():
        return path
    if str(checkpoint) in shipped_checkpoints():
        return SHIPPED_DIR / str(checkpoint)
    names = ", ".join(shipped_checkpoints()) or "none installed"
    raise CheckpointError(
        f"{checkpoint}: no such folder, nor the name of a shipped checkpoint ({names})"
    )
