"""Stopping a training run without losing work, and failing fast when a peer process dies.

- `StopRequests`: while active, SIGTERM (a scheduler's preemption notice,
  `kill`) and SIGINT (Ctrl-C) only set a flag; the training loop saves a
  checkpoint at the current step and raises `TrainingInterrupted`. A second
  signal stops at once (KeyboardInterrupt), without saving.
- `CheckpointClock`: says when `train.checkpoint_minutes` of wall time have
  passed since the last save, so a crash loses minutes, not a
  `checkpoint_every` interval.
- `agree`: the OR of per-process flags over every process, so all processes
  of a multi-host run save and stop at the same step.
- `PeerFailure`: a multi-host step that failed, with what to do about it.
"""

from __future__ import annotations

from collections.abc import Sequence
import signal
import threading
import time

import jax
from jax.experimental import multihost_utils
import numpy as np

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class TrainingInterrupted(Exception):
  """A signal stopped training after the checkpoint of `step` was written.

  `signal_number` is None on the processes of a multi-host run that stopped
  because another one got the signal. `exit_code` is the shell's 128 + signal.
  """

  def __init__(self, signal_number: int | None, step: int, checkpoint_dir):
    self.signal_number = signal_number
    self.step = step
    self.exit_code = 128 + (signal_number or signal.SIGTERM)
    name = signal.Signals(signal_number).name if signal_number else "a signal to another process"
    super().__init__(
      f"stopped by {name} after step {step}; saved checkpoint {step} in {checkpoint_dir}. "
      f"Run the same command again to resume from it."
    )


class PeerFailure(RuntimeError):
  """A step of a multi-host run failed; most often another process died."""

  def __init__(self, step: int, error: BaseException, last_checkpoint: int | None, checkpoint_dir):
    restart = (
      "start the same command on every host again to resume from it"
      if last_checkpoint is not None
      else "start the same command on every host again to start over"
    )
    saved = (
      f"The last checkpoint is step {last_checkpoint} in {checkpoint_dir}"
      if last_checkpoint is not None
      else f"There is no checkpoint in {checkpoint_dir} yet"
    )
    super().__init__(
      f"process {jax.process_index()} of {jax.process_count()}: step {step} failed: "
      f"{type(error).__name__}: {error}\nIn a multi-host run this usually means another process stopped or lost "
      f"its connection (its own log says why). {saved}; {restart}."
    )


class StopRequests:
  """Context manager that turns SIGTERM / SIGINT into a stop request.

  Handlers are installed only in the main thread (Python allows no other) and
  the previous ones are put back on exit.
  """

  def __init__(self):
    self.signal_number: int | None = None
    self._previous = {}

  @property
  def requested(self) -> bool:
    return self.signal_number is not None

  def _handle(self, signal_number, frame) -> None:
    del frame
    if self.requested:
      raise KeyboardInterrupt(f"second {signal.Signals(signal_number).name}: stopped without saving")
    self.signal_number = signal_number
    print(
      f"\n{signal.Signals(signal_number).name}: saving a checkpoint after this step, then stopping "
      "(send it again to stop at once without saving)",
      flush=True,
    )

  def __enter__(self) -> StopRequests:
    if threading.current_thread() is threading.main_thread():
      self._previous = {s: signal.signal(s, self._handle) for s in STOP_SIGNALS}
    return self

  def __exit__(self, *exc_info) -> None:
    for s, handler in self._previous.items():
      signal.signal(s, handler)
    self._previous = {}


class CheckpointClock:
  """`due()` once `minutes` of wall time have passed since the start or the last `restart()`; 0 = never."""

  def __init__(self, minutes: float):
    if minutes < 0:
      raise ValueError(f"config.train.checkpoint_minutes must be >= 0 (0 = off), got {minutes}")
    self._seconds = 60.0 * minutes
    self.restart()

  def restart(self) -> None:
    self._since = time.monotonic()

  def due(self) -> bool:
    return self._seconds > 0 and time.monotonic() - self._since >= self._seconds


def agree(flags: Sequence[bool]) -> tuple[bool, ...]:
  """Each flag OR-ed over every process (the same answer everywhere); local when there is one process."""
  if jax.process_count() == 1:
    return tuple(bool(f) for f in flags)
  gathered = np.asarray(multihost_utils.process_allgather(np.asarray(flags, np.int32)))
  return tuple(bool(f) for f in gathered.reshape(-1, len(flags)).max(axis=0))
