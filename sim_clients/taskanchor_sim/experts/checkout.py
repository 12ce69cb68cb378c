"""Expert for Checkout: grasp, turn the barcode to the scanner, hover, scan, hover, bin."""

from __future__ import annotations

import numpy as np

from taskanchor_sim.experts import targets as tg
from taskanchor_sim.experts.motions import pick_up, put_down
from taskanchor_sim.experts.program import CLOSED, ProgramBuilder, ScriptedExpert, Segment
from taskanchor_sim.tasks.checkout import CheckoutEnv


def _hover(env: CheckoutEnv) -> np.ndarray:
    return np.array([*env.hover_point(), tg.place_yaw(env, 0.0, exact=True)])


def _reader(env: CheckoutEnv) -> np.ndarray:
    point = env.scan_point()
    return np.array([*point, tg.place_yaw(env, 0.0, exact=True)])


class CheckoutExpert(ScriptedExpert):
    env: CheckoutEnv

    def program(self) -> list[Segment]:
        b = ProgramBuilder()
        pick_up(b, "box")
        b.carry("box", _hover)
        b.decision("before scan", at=_hover)
        b.carry("box", _reader)
        b.wait(lambda env: env.scans == 1 and not env.flashing, grip=CLOSED)
        b.carry("box", _hover)
        b.decision("after scan", at=_hover)
        put_down(b, "box", tg.marker("bin"))
        b.home()
        return b.segments
