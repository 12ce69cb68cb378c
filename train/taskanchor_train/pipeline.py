"""The two training stages of docs/method.md section 5, end to end: demonstrations -> checkpoint.

Stage 1 trains the reactive VLA (encoder, fusion, flow head) on every task's demonstrations:
the "pretrained VLA" and the baseline. It has two phases: first the gripper's pose is blanked
in a `state_dropout` share of the samples, so that the policy must read its images; then, for
the last `pose_steps` updates, the pose is always given. Stage 2 freezes the encoder and
caches its features, adds the adapter (variants other than `reactive`), trains only the adapter
for a warm-up, then adapter + fusion + action head with L = L_act + lambda_coord * L_coord, the
prompt built from the ground-truth coordinate p* (teacher forcing). `reactive` gets the same
stage-2 budget on fusion + action head alone. The variants with the coordinate in the prompt
add the twins' loss (twins.py) to stage 2's.

A run keeps a resumable state in its folder (resume.py): `resume=True` continues an interrupted
run where it stopped, to the weights an uninterrupted run ends with.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from taskanchor.adapter import build_prompt
from taskanchor.backbone import BackboneConfig
from taskanchor.backbone.tokenizer import vocabulary_of
from taskanchor.policy import (
    Variant,
    VLAPolicy,
    build_policy,
    load_checkpoint,
    save_checkpoint,
    small_adapter_config,
)
from taskanchor.policy.interface import EXECUTION
from taskanchor.policy.plugin import plugin_policy
from taskanchor_train.batches import sample_episode_steps, sample_frames
from taskanchor_train.config import TrainConfig
from taskanchor_train.data import DemoData, concatenate, load_demos
from taskanchor_train.features import encode_all
from taskanchor_train.loop import optimise
from taskanchor_train.objects import ObjectProbe
from taskanchor_train.reconstruction import GridDecoder, reconstruction_loss
from taskanchor_train.resume import SAVE_EVERY, Carry, Run
from taskanchor_train.twins import twin_frames

STAGE1_DIR = "stage1"
# The stages' names in the log and in the loop's profiler ranges (loop.UPDATE).
STAGE1_BLANKED, STAGE1_POSED = "stage1-pose-blanked", "stage1"


def stage2_name(variant: Variant) -> str:
    return f"stage2-{variant.value}"


@dataclass(frozen=True)
class TrainResult:
    policy: VLAPolicy
    out: Path
    log: list[dict[str, float]]
    wall_s: dict[str, float]


class _Batches:
    """Tensors of sampled frames: states and action chunks normalized, prompts built."""

    def __init__(self, data: DemoData, policy: VLAPolicy) -> None:
        self.data, self.policy = data, policy

    def targets(
        self, frames: np.ndarray, rng: np.random.Generator | None = None, drop: float = 0.0
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalized states and chunks; with `rng`, a `drop` share of the states is blanked
        (the mean state) so that the images, not the gripper's pose, must tell the motion."""
        norm = self.policy.normalizer
        raw_state = torch.from_numpy(self.data.state[frames])
        chunk = norm.action(torch.from_numpy(self.data.chunks[frames]), raw_state)
        state = norm.state(raw_state)
        if rng is not None and drop > 0:
            state[torch.from_numpy(rng.random(len(frames)) < drop)] = 0.0
        return state, chunk

    def prompts(
        self, frames: np.ndarray, with_coordinate: bool, coordinates: np.ndarray | None = None
    ) -> list[str]:
        """The frames' prompts, with p* in them unless other `coordinates` (B,) are given."""
        texts = self.data.instructions_of(frames)
        if not with_coordinate:
            return [build_prompt(t, None) for t in texts]
        values = self.data.coordinate[frames] if coordinates is None else coordinates
        return [build_prompt(t, float(p)) for t, p in zip(texts, values, strict=True)]


def train(
    data_dir: Path | Sequence[Path],
    variant: Variant,
    out: Path,
    config: TrainConfig | None = None,
    pretrained: Path | None = None,
    progress: bool = True,
    backbone: BackboneConfig | None = None,
    record: dict[str, Any] | None = None,
    resume: bool = False,
    save_every: int = SAVE_EVERY,
) -> TrainResult:
    """`data_dir`: one demonstration dataset, or several trained on as one.
    `pretrained`: skip stage 1 and start stage 2 from this stage-1 checkpoint.
    `config.stage2_steps == 0`: stage 1 alone; the result is the checkpoint OUT/stage1.
    `backbone`: the architecture of a new model (default BackboneConfig()), whose state and
    action widths are the data's; a pretrained checkpoint brings its own, and they must match.
    `record`: more of the checkpoint's training record (the recipe).
    `resume`: continue the interrupted run in `out`, started with the same arguments.
    `save_every`: updates between two saves of the resumable state (also saved at each phase's
    end, and on SIGINT or SIGTERM, which then raise resume.Interrupted).
    Raises resume.ResumeError or resume.RunFinished where `resume` cannot continue."""
    if backbone is not None and pretrained:
        raise ValueError("backbone configures a new model; a pretrained checkpoint brings its own")
    config = config or TrainConfig()
    if pretrained and config.stage2_steps == 0:
        raise ValueError("pretrained skips stage 1 and stage2_steps is 0: nothing to train")
    if config.twin_weight > 0 and not variant.uses_coordinate:
        raise ValueError(f"the twins' loss needs a coordinate: {variant.value} has none")
    out = Path(out)
    data_dirs = [Path(data_dir)] if isinstance(data_dir, str | Path) else list(data_dir)
    if not data_dirs:
        raise ValueError("no demonstration dataset given")
    source = str(Path(pretrained).resolve()) if pretrained else None
    new_model = None if pretrained else (backbone or BackboneConfig()).to_dict()
    spec = _spec(
        data_dirs, config, record, variant=variant.value, pretrained=source, backbone=new_model
    )
    phases = _phases(config, variant, pretrained)
    run = (Run.resume if resume else Run.start)(out, spec, phases, save_every)
    with run.interruptible():
        return _train_stages(
            data_dirs, variant, out, config, pretrained, progress, backbone, record, run
        )


def _train_stages(
    data_dirs: list[Path],
    variant: Variant,
    out: Path,
    config: TrainConfig,
    pretrained: Path | None,
    progress: bool,
    backbone: BackboneConfig | None,
    record: dict[str, Any] | None,
    run: Run,
) -> TrainResult:
    torch.manual_seed(config.seed)
    wall: dict[str, float] = {}
    t = time.perf_counter()
    # resumed in stage 2: stage 1 is done, its checkpoint written
    source = pretrained or (out / STAGE1_DIR if run.skips(STAGE1_POSED) else None)
    reference = load_checkpoint(source) if source else None
    backbone_config = reference.backbone.config if reference else (backbone or BackboneConfig())
    if config.replan_stride > backbone_config.horizon:
        raise ValueError(
            f"replan_stride {config.replan_stride} is longer than the model's chunk of "
            f"{backbone_config.horizon} actions"
        )
    data = concatenate([_load(root, backbone_config, config, progress) for root in data_dirs])
    if reference is not None:
        _require_widths(
            data, reference.backbone.config.state_dim, reference.backbone.config.action_dim, source
        )
    wall["load_data"] = time.perf_counter() - t
    train_ids, val_ids = data.split(config.val_fraction, config.seed)
    if not len(val_ids):  # nothing held out (--quick): validate on a fixed batch of training data
        val_ids = train_ids

    t = time.perf_counter()
    if reference is None:
        reference = _stage1_phases(
            data, backbone_config, (train_ids, val_ids), config, run, progress
        )
        provenance = _provenance(run, data_dirs, data, config, "stage 1", record)
        save_checkpoint(reference, out / STAGE1_DIR, training=provenance)
    wall["stage1"] = time.perf_counter() - t
    if config.stage2_steps == 0:
        wall["total"] = sum(wall.values())
        run.finish(out / STAGE1_DIR)
        return TrainResult(reference.eval(), out / STAGE1_DIR, run.rows, wall)

    t = time.perf_counter()
    features = encode_all(reference.backbone, data.images, progress=progress)
    wall["encode_features"] = time.perf_counter() - t

    t = time.perf_counter()
    policy = _stage2_policy(reference, variant, data, config.replan_stride)
    _stage2(policy, data, features, train_ids, val_ids, config, run, progress)
    wall["stage2"] = time.perf_counter() - t
    wall["total"] = sum(wall.values())
    provenance = _provenance(run, data_dirs, data, config, "stage 1 + stage 2", record)
    provenance.update(
        wall_s=wall, pretrained=str(pretrained) if pretrained else None, final=run.rows[-1]
    )
    save_checkpoint(policy.eval(), out, training=provenance)
    run.finish(out)
    return TrainResult(policy=policy.eval(), out=out, log=run.rows, wall_s=wall)


def train_adapter(
    data_dir: Path | Sequence[Path],
    factory: str,
    out: Path,
    config: TrainConfig | None = None,
    progress: bool = True,
    record: dict[str, Any] | None = None,
    resume: bool = False,
    save_every: int = SAVE_EVERY,
) -> TrainResult:
    """Stage 2 alone on a lab's own backbone (`module:factory`, docs/bring-your-own-vla.md):
    the backbone stays as it is; the adapter learns from the backbone's own action loss and the
    coordinate loss. The checkpoint names the factory and holds the adapter and normalisation.
    `resume`, `save_every`: as in `train`."""
    config = config or TrainConfig()
    if config.object_weight > 0:
        raise ValueError("object_weight trains the small VLA's fusion; a lab's own VLA is frozen")
    if config.replan_stride != EXECUTION["replanning"]:
        raise ValueError(
            f"a lab's own VLA is served at the interface's {EXECUTION['replanning']} steps a call; "
            f"replan_stride {config.replan_stride} would train its memory at another"
        )
    out = Path(out)
    data_dirs = [Path(data_dir)] if isinstance(data_dir, str | Path) else list(data_dir)
    torch.manual_seed(config.seed)
    policy = plugin_policy(factory, trained=True)
    phases = [stage2_name(policy.variant)]
    run_spec = _spec(data_dirs, config, record, policy=factory)
    run = (Run.resume if resume else Run.start)(out, run_spec, phases, save_every)
    with run.interruptible():
        return _train_adapter_stage(data_dirs, policy, factory, out, config, progress, record, run)


def _train_adapter_stage(
    data_dirs: list[Path],
    policy: VLAPolicy,
    factory: str,
    out: Path,
    config: TrainConfig,
    progress: bool,
    record: dict[str, Any] | None,
    run: Run,
) -> TrainResult:
    spec = policy.backbone.spec
    wall: dict[str, float] = {}
    t = time.perf_counter()
    parts = [
        load_demos(root, spec.cameras, spec.horizon, config.frame_stride, progress)
        for root in data_dirs
    ]
    data = concatenate(parts)
    _require_widths(data, spec.state_dim, spec.action_dim, factory)
    wall["load_data"] = time.perf_counter() - t
    policy.metadata = dataclasses.replace(policy.metadata, instructions=data.instructions)
    policy.normalizer.fit(torch.from_numpy(data.state), torch.from_numpy(data.chunks))
    train_ids, val_ids = data.split(config.val_fraction, config.seed)
    t = time.perf_counter()
    features = encode_all(policy.backbone, data.images, progress=progress)
    wall["encode_features"] = time.perf_counter() - t
    t = time.perf_counter()
    val = val_ids if len(val_ids) else train_ids
    _stage2(policy, data, features, train_ids, val, config, run, progress, True)
    wall["stage2"] = time.perf_counter() - t
    wall["total"] = sum(wall.values())
    provenance = _provenance(run, data_dirs, data, config, "stage 2 (adapter)", record)
    provenance.update(wall_s=wall, final=run.rows[-1])
    save_checkpoint(policy.eval(), out, training=provenance, factory=factory)
    run.finish(out)
    return TrainResult(policy=policy.eval(), out=out, log=run.rows, wall_s=wall)


# ---- stage 1 --------------------------------------------------------------------------------


def _stage1_phases(
    data: DemoData,
    backbone_config: BackboneConfig,
    split: tuple[np.ndarray, np.ndarray],
    config: TrainConfig,
    run: Run,
    progress: bool,
) -> VLAPolicy:
    """Stage 1's two phases (`TrainConfig.stage1_phases`): pose blanked, then pose given."""
    blanked, posed = config.stage1_phases
    phases = [(blanked, STAGE1_BLANKED, config.state_dropout), (posed, STAGE1_POSED, 0.0)]
    policy = None
    for steps, name, drop in phases:
        # the posed phase always runs: it builds the model; one the run resumed past is done
        if (steps or name == STAGE1_POSED) and not run.skips(name):
            policy = _stage1(
                data, backbone_config, *split, config, run, progress, policy, steps, name, drop
            )
    return policy


def _stage1(
    data: DemoData,
    backbone_config: BackboneConfig,
    train_ids: np.ndarray,
    val_ids: np.ndarray,
    config: TrainConfig,
    run: Run,
    progress: bool,
    start: VLAPolicy | None,
    steps: int,
    name: str,
    drop: float,
) -> VLAPolicy:
    """`start`: the previous phase's model; None for the first phase, and for the phase a run
    resumes in, which builds the same model anew and then loads its state."""
    if start is None:
        backbone_config = BackboneConfig.from_dict(
            {
                **backbone_config.to_dict(),
                "vocabulary": vocabulary_of(data.instructions),
                # a new model takes the widths of the robot it learns from
                "state_dim": data.widths[0],
                "action_dim": data.widths[1],
            }
        )
    else:
        backbone_config = start.backbone.config
    policy = build_policy(
        Variant.REACTIVE,
        backbone_config,
        None,
        instructions=data.instructions,
        trained=True,
        description="stage 1: the reactive VLA trained on every task's demonstrations",
        replanning=config.replan_stride,
    )
    if start is None:
        policy.normalizer.fit(torch.from_numpy(data.state), torch.from_numpy(data.chunks))
    else:  # the second phase continues the first: same weights, same normalisation
        policy.backbone.load_state_dict(start.backbone.state_dict())
        policy.normalizer.load_state_dict(start.normalizer.state_dict())
    decoder = GridDecoder(backbone_config)
    probe = _object_probe(data, backbone_config.d_model, config)
    backbone, batches = policy.backbone.train(), _Batches(data, policy)
    rng, generator = np.random.default_rng(config.seed), torch.Generator().manual_seed(config.seed)

    def step(_: int) -> dict[str, torch.Tensor]:
        frames = sample_frames(rng, data, train_ids, config.batch_size)
        images = torch.from_numpy(data.images[frames])
        state, chunk = batches.targets(frames, rng, drop)
        X = backbone.encode_images(images)
        context, mask = backbone.context(X, batches.prompts(frames, False), state)
        head = backbone.action_head
        condition = head.condition(X)
        rows = torch.from_numpy(data.planned(frames))
        action_loss = (
            head.loss(
                chunk[rows],
                context[rows],
                mask[rows],
                generator,
                config.flow_samples,
                None if condition is None else condition[rows],
            )
            if len(rows)
            else X.new_zeros(())
        )
        recon_loss = reconstruction_loss(decoder, X, images)
        losses = {"action_loss": action_loss, "recon_loss": recon_loss}
        loss = action_loss + config.recon_weight * recon_loss
        if probe is not None:
            losses["object_loss"] = probe.loss(context, data.objects[frames])
            loss = loss + config.object_weight * losses["object_loss"]
        return {"loss": loss, **losses}

    val_frames = _validation_frames(data, val_ids, config)

    @torch.no_grad()
    def validate() -> dict[str, float]:
        backbone.eval()
        state, chunk = batches.targets(val_frames)
        X = backbone.encode_images(torch.from_numpy(data.images[val_frames]))
        g = torch.Generator().manual_seed(0)
        loss = backbone.action_loss(X, batches.prompts(val_frames, False), state, chunk, g)
        backbone.train()
        return {"action_loss": float(loss)}

    trained = {"policy": policy, "decoder": decoder, **_probe_module(probe)}
    params = [*backbone.parameters(), *decoder.parameters()]
    params += [] if probe is None else list(probe.parameters())
    carry = Carry(trained, {"batches": rng}, {"noise": generator})
    validation = validate if len(val_frames) else None
    optimise(params, step, steps, config, name, run, carry, validation, progress)
    return policy.eval()


# ---- stage 2 --------------------------------------------------------------------------------


def _stage2_policy(
    reference: VLAPolicy, variant: Variant, data: DemoData, replanning: int
) -> VLAPolicy:
    backbone_config = reference.backbone.config
    adapter_config = small_adapter_config(backbone_config) if variant.uses_adapter else None
    policy = build_policy(
        variant,
        backbone_config,
        adapter_config,
        instructions=data.instructions,
        trained=True,
        description=f"{variant.value}: stage 2 on frozen visual features of the stage-1 VLA",
        replanning=replanning,
    )
    policy.backbone.load_state_dict(reference.backbone.state_dict())
    policy.normalizer.load_state_dict(reference.normalizer.state_dict())
    return policy


def _stage2(
    policy: VLAPolicy,
    data: DemoData,
    features: torch.Tensor,
    train_ids: np.ndarray,
    val_ids: np.ndarray,
    config: TrainConfig,
    run: Run,
    progress: bool,
    frozen_backbone: bool = False,
) -> None:
    """`frozen_backbone`: only the adapter learns (a lab's own VLA, left as it is)."""
    backbone, adapter, variant = policy.backbone, policy.adapter, policy.variant
    if frozen_backbone:
        backbone.requires_grad_(False)
        downstream: list[torch.nn.Parameter] = []
    else:
        backbone.encoder.requires_grad_(False)  # frozen visual encoder: its features are cached
        downstream = [*backbone.fusion.parameters(), *backbone.action_head.parameters()]
    batches = _Batches(data, policy)
    rng, generator = (
        np.random.default_rng(config.seed + 1),
        torch.Generator().manual_seed(config.seed + 1),
    )
    episodes = config.batch_size // config.queries_per_episode
    # a lab's own VLA has no fusion to probe (train_adapter refuses the weight)
    probe = None if frozen_backbone else _object_probe(data, backbone.config.d_model, config)
    twins = twin_frames(data, features, config.memory_stride) if config.twin_weight > 0 else None
    if twins is not None and progress:
        print(f"twin frames: {np.mean(twins >= 0):.1%} of the frames", file=sys.stderr)

    def twin_loss(X: torch.Tensor, samples: np.ndarray, g: torch.Generator) -> torch.Tensor:
        """The flow loss of the twins' chunks from the samples' own inputs, under the twins'
        coordinates; 0 for a batch with no twin."""
        rows = np.flatnonzero(twins[samples] >= 0)
        rows = rows[data.planned(samples[rows])]  # both frames on plan: a miss is no twin
        rows = rows[data.planned(twins[samples[rows]])]
        if not len(rows):
            return X.new_zeros(())
        own, twin = samples[rows], twins[samples[rows]]
        norm = policy.normalizer
        raw_state = torch.from_numpy(data.state[own])
        chunk = norm.action(torch.from_numpy(data.chunks[twin]), raw_state)
        prompts = batches.prompts(own, True, data.coordinate[twin])
        return backbone.action_loss(X[rows], prompts, norm.state(raw_state), chunk, g)

    def action_losses(
        X: torch.Tensor, prompts: list[str], frames: np.ndarray, g: torch.Generator, k: int
    ) -> dict[str, torch.Tensor]:
        """The flow loss, and the objects' loss from the same fusion pass where it is on (a lab's
        own VLA offers the action loss alone: backbone/interface.py)."""
        kept = data.planned(frames)  # off-plan chunks: no action loss
        X, prompts, frames = X[kept], [prompts[i] for i in kept], frames[kept]
        if not len(frames):
            names = ["action_loss"] + ([] if probe is None else ["object_loss"])
            return {name: X.new_zeros(()) for name in names}
        state, chunk = batches.targets(frames)
        if probe is None:
            return {"action_loss": backbone.action_loss(X, prompts, state, chunk, g, k)}
        context, mask = backbone.context(X, prompts, state)
        head = backbone.action_head
        return {
            "action_loss": head.loss(chunk, context, mask, g, k, head.condition(X)),
            "object_loss": probe.loss(context, data.objects[frames]),
        }

    def weighted(parts: dict[str, torch.Tensor]) -> torch.Tensor:
        return parts["action_loss"] + config.object_weight * parts.get("object_loss", 0.0)

    def losses(frames_or_steps, train: bool) -> dict[str, torch.Tensor]:
        g = generator if train else torch.Generator().manual_seed(0)
        k = config.flow_samples if train else 1
        if adapter is None:
            frames = frames_or_steps
            X = features[frames].float()
            parts = action_losses(X, batches.prompts(frames, False), frames, g, k)
            return {"loss": weighted(parts), **parts}
        steps = frames_or_steps
        out_ = adapter.forward_episodes(
            features[steps.frames].float(),
            torch.from_numpy(steps.valid),
            torch.from_numpy(steps.query),
        )
        X = out_.X_tilde if variant.uses_residual else features[steps.samples].float()
        prompts = batches.prompts(steps.samples, variant.uses_coordinate)  # teacher forcing: p*
        parts = action_losses(X, prompts, steps.samples, g, k)
        if twins is not None:
            parts["twin_loss"] = twin_loss(X, steps.samples, g)
        coord_loss = F.mse_loss(out_.p, torch.from_numpy(data.coordinate[steps.samples]))
        return {
            "loss": weighted(parts)
            + config.lambda_coord * coord_loss
            + config.twin_weight * parts.get("twin_loss", 0.0),
            **parts,
            "coord_loss": coord_loss,
            "coord_mae": (out_.p - torch.from_numpy(data.coordinate[steps.samples]))
            .abs()
            .mean()
            .detach(),
        }

    def sample(r: np.random.Generator, pool: np.ndarray):
        if adapter is None:
            return sample_frames(r, data, pool, config.batch_size)
        return sample_episode_steps(
            r, data, pool, episodes, config.queries_per_episode, config.memory_stride
        )

    def step(i: int) -> dict[str, torch.Tensor]:
        warming_up = adapter is not None and i < config.adapter_warmup_steps
        for p in downstream:
            p.requires_grad_(not warming_up)
        return losses(sample(rng, train_ids), train=True)

    val_batch = sample(np.random.default_rng(12345), val_ids) if len(val_ids) else None
    modules = [m for m in (None if frozen_backbone else backbone, adapter) if m is not None]

    @torch.no_grad()
    def validate() -> dict[str, float]:
        for m in modules:
            m.eval()
        result = {k: float(v) for k, v in losses(val_batch, train=False).items() if k != "loss"}
        for m in modules:
            m.train()
        return result

    for m in modules:
        m.train()
    params = downstream + ([] if adapter is None else list(adapter.parameters()))
    params += [] if probe is None else list(probe.parameters())
    # a lab's frozen backbone comes from its factory: the state keeps what training changes
    trained = {"adapter": adapter, "normalizer": policy.normalizer} if frozen_backbone else None
    trained = trained or {"policy": policy, **_probe_module(probe)}
    carry = Carry(trained, {"batches": rng}, {"noise": generator})
    validation = validate if val_batch is not None else None
    optimise(
        params,
        step,
        config.stage2_steps,
        config,
        stage2_name(variant),
        run,
        carry,
        validation,
        progress,
    )


def _object_probe(data: DemoData, d_model: int, config: TrainConfig) -> ObjectProbe | None:
    """The objects' probe where `object_weight` asks for it (built on the data's targets)."""
    if config.object_weight == 0:
        return None
    if data.objects is None:
        raise ValueError(
            "object_weight > 0 needs the objects' positions (annotation.objects) in every "
            "dataset: record them with `taskanchor-sim record`, or set the weight to 0"
        )
    return ObjectProbe(d_model, data.objects)


def _probe_module(probe: ObjectProbe | None) -> dict[str, torch.nn.Module]:
    """The probe among a phase's trained modules (its resumable state), where there is one."""
    return {} if probe is None else {"object_probe": probe}


def _require_widths(data: DemoData, state_dim: int, action_dim: int, model: Path | str) -> None:
    """`model`: the checkpoint or factory the data must fit, for the message."""
    if data.widths != (state_dim, action_dim):
        raise ValueError(
            f"the data's state and action have {data.widths[0]} and {data.widths[1]} dimensions; "
            f"{model} takes {state_dim} and {action_dim}"
        )


def _load(root: Path, backbone: BackboneConfig, config: TrainConfig, progress: bool) -> DemoData:
    return load_demos(root, backbone.cameras, backbone.horizon, config.frame_stride, progress)


def _validation_frames(data: DemoData, val_ids: np.ndarray, config: TrainConfig) -> np.ndarray:
    if not len(val_ids):
        return np.zeros(0, np.int64)
    frames = sample_frames(
        np.random.default_rng(12345), data, val_ids, min(256, 4 * config.batch_size)
    )
    return frames[data.planned(frames)]


def _phases(config: TrainConfig, variant: Variant, pretrained: Path | None) -> list[str]:
    """The names of a run's optimisation loops, in order (each loop's `stage` in the log)."""
    blanked, _ = config.stage1_phases
    stage1 = [STAGE1_BLANKED, STAGE1_POSED] if blanked else [STAGE1_POSED]
    stage2 = [stage2_name(variant)] if config.stage2_steps else []
    return ([] if pretrained else stage1) + stage2


def _spec(
    data_dirs: Sequence[Path],
    config: TrainConfig,
    record: dict[str, Any] | None,
    **what: Any,
) -> dict[str, Any]:
    """What a run is started with and a resumed run must share: the recipe, the config, the
    data (absolute paths) and `what` it trains (variant, backbone or factory, pretrained)."""
    record = record or {}
    return {
        "recipe": record.get("recipe"),
        "recipe_version": record.get("recipe_version"),
        "config": config.to_dict(),
        "data": [str(root.resolve()) for root in data_dirs],
        **what,
    }


def _provenance(
    run: Run,
    data_dirs: Sequence[Path],
    data: DemoData,
    config: TrainConfig,
    stages: str,
    record: dict[str, Any] | None,
) -> dict:
    return {
        **(record or {}),
        "stages": stages,
        "data": [str(root) for root in data_dirs],
        "episodes": data.num_episodes,
        "frames": data.num_frames,
        "config": config.to_dict(),
        "command": " ".join(sys.argv),
        "resumed": run.resumed,
    }
