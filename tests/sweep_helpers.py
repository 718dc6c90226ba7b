"""A controller for sweep tests that raises when told to (imported by name)."""

from dataclasses import dataclass

from tracking.controllers.baseline import BaselineController, BaselineOptions


@dataclass(frozen=True)
class FlakyOptions(BaselineOptions):
    fail_at_step: int = -1  # raise at this step; -1: never


class FlakyController(BaselineController):
    name = "flaky"
    Options = FlakyOptions

    def act(self, k, state):
        if k == self.options.fail_at_step:
            raise RuntimeError(f"flaky controller told to fail at step {k}")
        return super().act(k, state)
