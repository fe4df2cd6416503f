"""When training ends: a step cap, an epoch count, or a plateau of the validation loss.

The plateau rule reads the validation history alone, so a resumed run, whose checkpoint holds that history,
continues the bookkeeping exactly where it stopped (nothing else to save or get out of step). Over the
evaluations in order: one *improves* when it is below the best so far by more than ``tol`` of it
(``v < best (1 - tol)``); after ``patience`` evaluations in a row that do not, the loss has *plateaued*. The
first ``lr_drops`` plateaus multiply the learning rate by ``lr_drop`` and start counting again (the best is
kept); the next one ends the run. This is the early stopping with learning-rate reduction on plateau of
Prechelt, "Early Stopping — But When?" (Neural Networks: Tricks of the Trade, 1998) and of
``torch.optim.lr_scheduler.ReduceLROnPlateau`` (threshold mode ``rel``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

STOP_REASONS = {
    "plateau": "the val loss plateaued",
    "epochs": "the epoch count was reached",
    "steps": "the step cap was reached",
    "signal": "stopped by a signal (run again to resume)",
}


@dataclass(frozen=True)
class Plateau:
    """The plateau bookkeeping after a validation history: index of the best evaluation (None without any),
    evaluations since the last improvement or learning-rate drop, the indices at which the learning rate
    dropped, and whether the run has converged (its last evaluation ended it)."""

    best: int | None
    waiting: int
    drops: tuple[int, ...]
    converged: bool


def plateau(val_loss: list[float], tol: float, patience: int, lr_drops: int) -> Plateau:
    """The :class:`Plateau` state after evaluations ``val_loss`` (in order); ``patience`` 0: never plateaus.
    A NaN evaluation does not improve. Evaluations after the one that converged are not read."""
    best, best_i, waiting, drops = math.inf, None, 0, []
    for i, v in enumerate(val_loss):
        if v < best * (1 - tol):
            best, best_i, waiting = float(v), i, 0
            continue
        waiting += 1
        if patience and waiting >= patience:
            if len(drops) == lr_drops:
                return Plateau(best_i, waiting, tuple(drops), True)
            drops.append(i)
            waiting = 0
    return Plateau(best_i, waiting, tuple(drops), False)


def end_step(steps: int, epochs: int, samples: int, batch: int) -> int:
    """The last step of a run capped at ``steps`` and, when ``epochs > 0``, at ``epochs`` passes over a train
    split of ``samples`` samples at ``batch`` a step (rounded up)."""
    return steps if epochs == 0 else min(steps, -(-epochs * samples // batch))


def epochs_done(step: int, samples: int, batch: int) -> float:
    """Passes over a train split of ``samples`` samples after ``step`` steps of ``batch``."""
    return step * batch / max(samples, 1)
