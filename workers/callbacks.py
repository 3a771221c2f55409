"""SB3 callbacks of a training task: progress reports and periodic actions (checkpoints).

Both check one integer per environment step and do their work every N timesteps, so they cost
nothing measurable next to the environment and the gradient steps.
"""

from __future__ import annotations

from collections.abc import Callable

from stable_baselines3.common.callbacks import BaseCallback

ProgressFn = Callable[[int, int], None]


class EveryTimesteps(BaseCallback):
    """Call `action(num_timesteps)` each time another `every` timesteps have been done."""

    def __init__(self, every: int, action: Callable[[int], None]) -> None:
        super().__init__(verbose=0)
        if every < 1:
            raise ValueError(f"every: must be >= 1, got {every}")
        self.every = every
        self.action = action
        self._next = every

    def _on_training_start(self) -> None:
        done = self.model.num_timesteps
        self._next = (done // self.every + 1) * self.every

    def _on_step(self) -> bool:
        done = self.model.num_timesteps
        if done >= self._next:
            self._next = (done // self.every + 1) * self.every
            self.action(done)
        return True


class ProgressCallback(EveryTimesteps):
    """Report `progress(done, total)` at the start, every `every` timesteps, and at the end.

    `done` is clamped to `total` (PPO finishes its last rollout, so it may run a little past).
    """

    def __init__(self, progress: ProgressFn, total: int, *, every: int = 2048) -> None:
        super().__init__(every, self._report)
        self.progress = progress
        self.total = total

    def _report(self, done: int) -> None:
        self.progress(min(done, self.total), self.total)

    def _on_training_start(self) -> None:
        super()._on_training_start()
        self._report(self.model.num_timesteps)

    def _on_training_end(self) -> None:
        self._report(self.model.num_timesteps)
