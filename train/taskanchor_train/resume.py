"""Resumable training: the state a run keeps in its folder, so that `--resume` continues an
interrupted run to the very weights an uninterrupted run ends with.

OUT/training_state.safetensors holds, as tensors, the weights and buffers of what the current
phase trains (the normalisation stats among them), the optimiser's moments and the torch
generators' states; in its metadata, one JSON document: the run's spec (recipe, variant, config,
data), where it stands (phase, updates done, the losses since the last log row), the optimiser's
settings, the learning-rate schedule, the numpy and python generators and the log so far. It is
written every `save_every` updates of a phase, at each phase's end, and when SIGINT or SIGTERM
arrives (after the update under way), to a temporary file renamed over the last one; once the
run's checkpoint is written it shrinks to a record that the run finished. Only safetensors and
json read it back: nothing in it is code.
"""

from __future__ import annotations

import json
import os
import random
import shlex
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save
from torch import nn

STATE_FILE = "training_state.safetensors"
LOG_FILE = "train_log.jsonl"
SAVE_EVERY = 500  # updates: a few minutes of the default recipe on a 2-core CPU
FORMAT, FORMAT_VERSION = "taskanchor-train-state", 1


class ResumeError(ValueError):
    """A run that cannot be resumed as asked: no state, an unreadable one, or other values."""


class RunFinished(Exception):
    """The run to resume had finished: there is nothing to continue."""


class Interrupted(Exception):
    """SIGINT or SIGTERM stopped the run after an update, its state saved."""

    def __init__(self, message: str, signum: int) -> None:
        super().__init__(message)
        self.signum = signum


@dataclass(frozen=True)
class Carry:
    """What a phase's next update depends on besides its optimiser and schedule: the modules it
    trains or reads (weights and buffers) and the generators its batches and noise come from."""

    modules: dict[str, nn.Module]
    rngs: dict[str, np.random.Generator] = field(default_factory=dict)
    generators: dict[str, torch.Generator] = field(default_factory=dict)


@dataclass
class Phase:
    """One optimisation loop of a run (a stage, or a phase of stage 1) and where it stands."""

    run: Run
    name: str
    steps: int
    optimizer: torch.optim.Optimizer
    schedule: torch.optim.lr_scheduler.LRScheduler
    carry: Carry
    update: int = 0  # updates done
    window: dict[str, list[float]] = field(default_factory=dict)  # losses since the last log row
    elapsed_s: float = 0.0

    def updated(self, update: int, elapsed_s: float) -> None:
        """After each update: saves the state when due; after a signal, raises Interrupted."""
        self.update, self.elapsed_s = update, elapsed_s
        signum = self.run.signum
        if signum is None and update % self.run.save_every and update < self.steps:
            return
        self.run.save(self)
        if signum is not None:
            raise Interrupted(
                f"{signal.Signals(signum).name} stopped {self.run.out} in {self.name} after update"
                f" {update} of {self.steps}; its state is in {self.run.path}",
                signum,
            )


class Run:
    """A training run's folder: its log, its training state, and the signals that interrupt it.

    `spec`: what the run was started with (JSON values); a resumed run must have the same.
    `phases`: the names of the run's loops, in order."""

    def __init__(
        self, out: Path, spec: dict[str, Any], phases: Sequence[str], save_every: int
    ) -> None:
        if save_every < 1:
            raise ValueError("save_every must be >= 1")
        self.out, self.path = Path(out), Path(out) / STATE_FILE
        self.spec = json.loads(json.dumps(spec))  # as it reads back: tuples are lists
        self.phases, self.save_every = list(phases), save_every
        self.command = shlex.join(sys.argv)
        self.rows: list[dict[str, Any]] = []  # the log rows of every phase so far
        self.resumed: list[dict[str, Any]] = []  # where earlier processes of the run stopped
        self.signum: int | None = None
        self._saved: dict[str, Any] | None = None  # the state to continue from, until it is
        self._resumes_in: str | None = None  # the phase it was saved in

    @classmethod
    def start(
        cls, out: Path, spec: dict[str, Any], phases: Sequence[str], save_every: int = SAVE_EVERY
    ) -> Run:
        """A new run in `out`, in place of a finished one's log and state there; an interrupted
        run there is not overwritten (ResumeError)."""
        run = cls(out, spec, phases, save_every)
        if _interrupted_run(run.out):
            raise ResumeError(
                f"{out} holds an interrupted run: continue it with --resume {out}, or remove "
                f"{run.path} to start again"
            )
        run.out.mkdir(parents=True, exist_ok=True)
        run.path.unlink(missing_ok=True)
        (run.out / LOG_FILE).unlink(missing_ok=True)
        return run

    @classmethod
    def resume(
        cls, out: Path, spec: dict[str, Any], phases: Sequence[str], save_every: int = SAVE_EVERY
    ) -> Run:
        """The run in `out`, continued where its state was saved. Raises ResumeError (no or
        an unreadable state, or other values than `spec`) or RunFinished."""
        run = cls(out, spec, phases, save_every)
        saved = read_state(out)
        differences = _differences(saved["spec"], run.spec)
        if differences:
            raise ResumeError(
                f"{out} was started with other values: {'; '.join(differences)}. "
                f"It was started by: {saved['command']}"
            )
        if saved["finished"]:
            raise RunFinished(
                f"{out} finished: its checkpoint is {saved['checkpoint']}; nothing to resume"
            )
        if saved["phase"] not in run.phases:
            raise ResumeError(f"{run.path}: phase {saved['phase']!r} is not one of this run's")
        run.rows, run._saved, run._resumes_in = saved["log"], saved, saved["phase"]
        run.command = saved["command"]  # the command that started it
        run.resumed = [*saved["resumed"], {"phase": saved["phase"], "update": saved["update"]}]
        (run.out / LOG_FILE).write_text("".join(json.dumps(row) + "\n" for row in run.rows))
        print(
            f"resuming {out}: {saved['phase']} from update {saved['update']} of {saved['steps']}",
            file=sys.stderr,
        )
        return run

    def skips(self, phase: str) -> bool:
        """Whether the run resumes in a later phase than `phase`, whose work is then done."""
        if self._resumes_in is None:
            return False
        return self.phases.index(self._resumes_in) > self.phases.index(phase)

    def phase(
        self,
        name: str,
        steps: int,
        optimizer: torch.optim.Optimizer,
        schedule: torch.optim.lr_scheduler.LRScheduler,
        carry: Carry,
    ) -> Phase:
        """The loop `name`, restored from the state if the run resumes in it. Build its modules,
        optimiser and generators first, as a new loop would: restoring overwrites them."""
        phase = Phase(self, name, steps, optimizer, schedule, carry)
        if self._saved is not None and self._saved["phase"] == name:
            self._restore(phase, self._saved)
            self._saved = None
        return phase

    def log(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        with (self.out / LOG_FILE).open("a") as f:
            f.write(json.dumps(row) + "\n")

    @contextmanager
    def interruptible(self) -> Iterator[None]:
        """SIGINT and SIGTERM stop the run after the update under way, with its state saved; a
        second one stops it at once. Python lets only the main thread take signals."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        kinds = (signal.SIGINT, signal.SIGTERM)
        previous = {s: signal.getsignal(s) or signal.SIG_DFL for s in kinds}

        def stop(signum: int, _frame: object) -> None:
            self.signum = signum
            signal.signal(signum, previous[signum])
            name = signal.Signals(signum).name
            print(
                f"\n{name}: saving the state after this update ({name} again: stop now)",
                file=sys.stderr,
            )

        for s in kinds:
            signal.signal(s, stop)
        try:
            yield
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)

    def save(self, phase: Phase) -> None:
        tensors = {"rng.torch": torch.get_rng_state()}
        for name, module in phase.carry.modules.items():
            for key, value in module.state_dict().items():
                tensors[f"module.{name}.{key}"] = value.detach().contiguous()
        optimizer = phase.optimizer.state_dict()
        for index, moments in optimizer["state"].items():
            for key, value in moments.items():
                tensors[f"optimizer.{index}.{key}"] = value
        for name, generator in phase.carry.generators.items():
            tensors[f"generator.{name}"] = generator.get_state()
        numpy_global = np.random.get_state(legacy=False)
        numpy_global["state"]["key"] = numpy_global["state"]["key"].tolist()
        document = self._header(finished=False) | {
            "phase": phase.name,
            "update": phase.update,
            "steps": phase.steps,
            "window": phase.window,
            "elapsed_s": phase.elapsed_s,
            "log": self.rows,
            "resumed": self.resumed,
            "optimizer": optimizer["param_groups"],
            "schedule": phase.schedule.state_dict(),
            "rngs": {name: rng.bit_generator.state for name, rng in phase.carry.rngs.items()},
            "rng_numpy": numpy_global,
            "rng_python": random.getstate(),
        }
        _write(self.path, save(tensors, metadata={"state": json.dumps(document)}))

    def finish(self, checkpoint: Path) -> None:
        """The run's checkpoint is written: the state shrinks to a record that it finished."""
        document = self._header(finished=True) | {"checkpoint": str(Path(checkpoint).resolve())}
        _write(self.path, save({}, metadata={"state": json.dumps(document)}))

    def _header(self, finished: bool) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "finished": finished,
            "spec": self.spec,
            "command": self.command,
        }

    def _restore(self, phase: Phase, saved: dict[str, Any]) -> None:
        try:
            tensors = load_file(str(self.path))
            for name, module in phase.carry.modules.items():
                prefix = f"module.{name}."
                module.load_state_dict(
                    {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
                )
            moments: dict[int, dict[str, torch.Tensor]] = {}
            for key, value in tensors.items():
                if key.startswith("optimizer."):
                    _, index, name = key.split(".", 2)
                    moments.setdefault(int(index), {})[name] = value
            phase.optimizer.load_state_dict({"state": moments, "param_groups": saved["optimizer"]})
            phase.schedule.load_state_dict(saved["schedule"])
            for name, rng in phase.carry.rngs.items():
                rng.bit_generator.state = saved["rngs"][name]
            for name, generator in phase.carry.generators.items():
                generator.set_state(tensors[f"generator.{name}"])
            torch.set_rng_state(tensors["rng.torch"])
            numpy_global = saved["rng_numpy"]
            numpy_global["state"]["key"] = np.array(numpy_global["state"]["key"], np.uint32)
            np.random.set_state(numpy_global)
            version, internal, gauss = saved["rng_python"]
            random.setstate((version, tuple(internal), gauss))
        except (KeyError, RuntimeError, ValueError, SafetensorError) as error:
            raise ResumeError(f"{self.path} does not continue this run: {error}") from None
        phase.update, phase.window = saved["update"], saved["window"]
        phase.elapsed_s = saved["elapsed_s"]


def read_state(run: Path) -> dict[str, Any]:
    """The JSON document of the training state in the run folder `run` (its tensors stay on
    disk). Raises ResumeError where there is none or it cannot be read."""
    path = Path(run) / STATE_FILE
    if not path.is_file():
        raise ResumeError(
            f"no training state in {run} ({STATE_FILE}): not a taskanchor-train run, or stopped "
            "before its first save; start it again without --resume"
        )
    try:
        with safe_open(str(path), framework="pt") as f:
            document = json.loads((f.metadata() or {})["state"])
        if (document["format"], document["format_version"]) != (FORMAT, FORMAT_VERSION):
            raise ValueError(f"not a {FORMAT} v{FORMAT_VERSION} state")
    except (KeyError, ValueError, SafetensorError) as error:
        raise ResumeError(f"{path} cannot be read ({error}); start the run again") from None
    return document


def _interrupted_run(out: Path) -> bool:
    try:
        return not read_state(out)["finished"]
    except ResumeError:  # none, or unreadable: nothing to continue
        return False


def _differences(saved: dict[str, Any], now: dict[str, Any], prefix: str = "") -> list[str]:
    """'field: saved value, now value' for every field that differs, nested fields dotted."""
    differences = []
    for key in sorted(saved.keys() | now.keys()):
        before, after = saved.get(key), now.get(key)
        if isinstance(before, dict) and isinstance(after, dict):
            differences += _differences(before, after, f"{prefix}{key}.")
        elif before != after:
            differences.append(f"{prefix}{key} was {before!r}, now {after!r}")
    return differences


def _write(path: Path, blob: bytes) -> None:
    """Whole or not at all: a crash leaves the last state, never half of a new one."""
    temporary = path.with_name(path.name + ".tmp")
    with temporary.open("wb") as f:
        f.write(blob)
        f.flush()
        os.fsync(f.fileno())
    os.replace(temporary, path)
