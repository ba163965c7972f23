"""Mixed precision (`model.dtype`): one bfloat16 train step of the tiny model against float32.

One tiny stage-1 model (batch 1, one vehicle) on the synthetic batch of
`gair_jax.data.synthetic`; init runs once (float32) and both dtypes
step from the same variables, so there are two step compiles in all.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs import stage1
from gair_jax.data.synthetic import synthetic_batch
from gair_jax.train import train


def _tiny_config(dtype: str):
  config = stage1.get_config("tiny")
  config.data.batch_size = 1
  config.data.max_vehicles = 1
  config.model.dtype = dtype
  config.train.xla_optimizations = False  # one step each: compiling is the cost (the rounding is what is tested)
  return config


@pytest.mark.slow
def test_bfloat16_step_keeps_float32_state_and_close_loss():
  mesh = train.make_mesh()
  variables, results = None, {}
  for dtype in ("float32", "bfloat16"):
    config = _tiny_config(dtype)
    compiled = train.compiled_for(config, mesh=mesh)
    batch = train.global_batch(synthetic_batch(config, 1), compiled.batch_sharding)
    if variables is None:
      variables = compiled.init(jax.random.key(0), batch)
      variables = {"params": variables["params"], "batch_stats": variables["batch_stats"]}
    fresh = jax.tree.map(jnp.copy, variables)  # the step donates its state
    state = {
      **fresh,
      "opt_state": compiled.opt_init(fresh["params"]),
      "step": jax.device_put(jnp.zeros((), jnp.int32), compiled.replicated),
    }
    new_state, metrics = compiled.step(state, batch, np.float32(config.train.learning_rate))
    results[dtype] = (float(metrics["total"]), bool(metrics["finite"]), new_state)

  loss32, finite32, _ = results["float32"]
  loss16, finite16, state16 = results["bfloat16"]
  assert finite32 and finite16
  # bfloat16 really ran (a different rounding), and stayed close to float32.
  assert loss16 != loss32
  np.testing.assert_allclose(loss16, loss32, rtol=5e-2)
  dtypes = {
    x.dtype
    for x in jax.tree.leaves((state16["params"], state16["batch_stats"], state16["opt_state"]))
    if jnp.issubdtype(x.dtype, jnp.floating)
  }
  assert dtypes == {jnp.dtype(jnp.float32)}
  assert int(state16["step"]) == 1
