"""What `bench_conv.py` and `bench_batch_norm.py` share: one traced model init under an interceptor, best-of timing."""

from __future__ import annotations

from collections.abc import Callable
import time

import flax.linen as nn
import jax
import jax.numpy as jnp

from gair_jax import models
from gair_jax.data import synthetic


def trace_model_init(config, record: Callable) -> None:
  """Traces ``model.init`` (shapes only) on a synthetic batch of ``config`` with flax interceptor ``record``."""
  batch = jax.tree.map(jnp.asarray, synthetic.synthetic_batch(config, config.data.batch_size))
  with nn.intercept_methods(record):
    jax.eval_shape(lambda b: models.build_model(config.model).init(jax.random.key(0), b, train=False), batch)


def best_of(fn, args, repeats: int) -> float:
  """Fastest of ``repeats`` timed calls of ``fn(*args)`` in seconds, after one untimed call (compilation)."""
  jax.block_until_ready(fn(*args))
  times = []
  for _ in range(repeats):
    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    times.append(time.perf_counter() - start)
  return min(times)
