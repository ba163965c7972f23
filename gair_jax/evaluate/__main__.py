"""`python -m gair_jax.evaluate --config configs/eval.py[:tiny] --workdir DIR`: see `gair_jax.evaluate.evaluate`."""

from absl import app

from gair_jax.evaluate import evaluate

if __name__ == "__main__":
  evaluate.define_flags()
  app.run(evaluate.main)
