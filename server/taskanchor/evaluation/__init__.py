"""Evaluating a policy in this process on the MuJoCo suite (needs the `taskanchor-sim` package)."""

from taskanchor.evaluation.inprocess import InProcessSession, execution_protocol, in_process_opener

__all__ = ["InProcessSession", "execution_protocol", "in_process_opener"]
