"""A Ctrl-C arriving mid-training, for the tests of what a trainer does with one."""

import contextlib
import signal

from diffusion.trainer import Trainer


@contextlib.contextmanager
def ctrl_c_during_step(monkeypatch, n: int):
    """Inside, SIGINT arrives during training step ``n`` (after its update) and Python's own Ctrl-C handler is
    installed, whatever this process inherited (a shell's background job ignores SIGINT); both are undone
    on leaving."""
    step = Trainer.train_step

    def interrupted(self, batch, rng):
        loss = step(self, batch, rng)
        if self.step == n:
            signal.raise_signal(signal.SIGINT)
        return loss

    monkeypatch.setattr(Trainer, "train_step", interrupted)
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, inherited)
        monkeypatch.setattr(Trainer, "train_step", step)
