"""MuJoCo tasks that a reactive policy cannot solve, with scripted experts.

Importing the package registers `taskanchor/<Task>-v0` for every task in `tasks.TASKS`.
"""

import os

# Offscreen rendering on a machine without a display; must be set before mujoco is imported.
os.environ.setdefault("MUJOCO_GL", "egl")

from taskanchor_sim.registration import register_all

register_all()

__version__ = "0.1.0"
