"""Rendering cost of the MuJoCo suite: milliseconds per frame per camera, and per control step.

For each image size, one environment runs its scripted expert; between control steps (not
timed) each camera is rendered on its own and timed (`mujoco.Renderer.update_scene` +
`render`, which includes reading the pixels back). A burn-in of `warmup` frames is discarded
first. The full `env.step` (50 physics sub-steps + both cameras) is timed as well. Shadows and
multisampling are off in every scene (`<quality shadowsize="0" offsamples="0"/>`).

    python -m taskanchor_bench.render_cost --output benchmarks/results/render.md
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from taskanchor_sim.env import CAMERAS
from taskanchor_sim.experts import make_expert
from taskanchor_sim.rollout import make_env

DEFAULT_SIZES = (64, 96, 128, 224)


def _stats_ms(samples_s: Sequence[float]) -> dict[str, float]:
    ms = np.asarray(samples_s) * 1e3
    return {
        "mean_ms": float(ms.mean()),
        "p50_ms": float(np.percentile(ms, 50)),
        "p95_ms": float(np.percentile(ms, 95)),
        "max_ms": float(ms.max()),
    }


def measure_size(task: str, image_size: int, frames: int, warmup: int) -> dict[str, Any]:
    """Time `frames` renders per camera and `frames` env steps at one image size."""
    env = make_env(task, image_size)
    expert = make_expert(env)
    seed = 0
    env.reset(seed=seed)
    expert.reset()
    render_s: dict[str, list[float]] = {camera: [] for camera in CAMERAS}
    step_s: list[float] = []
    for i in range(warmup + frames):
        for camera in CAMERAS:
            start = time.perf_counter()
            env.render_camera(camera)
            elapsed = time.perf_counter() - start
            if i >= warmup:
                render_s[camera].append(elapsed)
        action = expert.act()
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        elapsed = time.perf_counter() - start
        if i >= warmup:
            step_s.append(elapsed)
        if terminated or truncated:  # keep the scene moving: next episode
            seed += 1
            env.reset(seed=seed)
            expert.reset()
    env.close()
    return {
        "image_size": image_size,
        "frames": frames,
        "cameras": {camera: _stats_ms(samples) for camera, samples in render_s.items()},
        "env_step": _stats_ms(step_s),
    }


def run(
    image_sizes: Sequence[int] = DEFAULT_SIZES,
    frames: int = 500,
    warmup: int = 50,
    task: str = "PutBackBlock",
) -> dict[str, Any]:
    """Measure every image size; the configuration, the machine and one row per size."""
    return {
        "config": {"task": task, "frames": frames, "warmup": warmup},
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "cpu_count": os.cpu_count(),
            "load_average_1m": os.getloadavg()[0],
            "mujoco_gl": os.environ.get("MUJOCO_GL", ""),
        },
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "results": [measure_size(task, size, frames, warmup) for size in image_sizes],
    }


def to_markdown(results: dict[str, Any], command: str) -> str:
    """The results as the page committed under benchmarks/results/."""
    config, machine = results["config"], results["machine"]
    lines = [
        "# Rendering cost of the MuJoCo suite",
        "",
        f"Command: `{command}`",
        "",
        f"Machine: {machine['platform']}, {machine['processor']}, {machine['cpu_count']} CPUs "
        f"(no GPU), Python {machine['python']}, MUJOCO_GL={machine['mujoco_gl']}, load "
        f"{machine['load_average_1m']:.2f} (1 min) at start; {results['date']}.",
        "",
        f"Setup: `{config['task']}` with its scripted expert driving the scene; per image size "
        f"{config['warmup']} burn-in frames, then {config['frames']} measured frames per camera. "
        "A frame is `Renderer.update_scene` + `render` (pixels read back into a new array); "
        "an env step is 50 physics sub-steps of 2 ms plus one frame from each camera. Shadows "
        "and multisampling off.",
        "",
        "| size (px) | main mean (ms) | main p95 (ms) | wrist mean (ms) | wrist p95 (ms) "
        "| env.step mean (ms) | env.step p95 (ms) |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in results["results"]:
        main, wrist, step = row["cameras"]["main"], row["cameras"]["wrist"], row["env_step"]
        lines.append(
            f"| {row['image_size']} | {main['mean_ms']:.3f} | {main['p95_ms']:.3f} | "
            f"{wrist['mean_ms']:.3f} | {wrist['p95_ms']:.3f} | {step['mean_ms']:.2f} | "
            f"{step['p95_ms']:.2f} |"
        )
    lines += [
        "",
        "The machine is shared with other processes, so the p95 column is an upper bound of",
        "what a quiet core does.",
        "",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--image-sizes", type=int, nargs="+", default=list(DEFAULT_SIZES), help="pixels"
    )
    parser.add_argument("--frames", type=int, default=500, help="measured frames per camera")
    parser.add_argument("--warmup", type=int, default=50, help="burn-in frames, not measured")
    parser.add_argument("--task", default="PutBackBlock", help="the scene to render")
    parser.add_argument("--output", help="write the markdown page here (default: print it)")
    args = parser.parse_args(argv)
    results = run(args.image_sizes, args.frames, args.warmup, args.task)
    argv_text = " ".join(sys.argv[1:] if argv is None else argv)
    page = to_markdown(results, f"python -m taskanchor_bench.render_cost {argv_text}".strip())
    if args.output:
        with open(args.output, "w") as handle:
            handle.write(page)
    else:
        print(page)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
