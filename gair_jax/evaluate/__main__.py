"""`python -m gair_jax.evaluate --config configs/eval.py[:tiny] --workdir DIR`: see `gair_jax.evaluate.evaluate`."""

from absl import app
from absl import flags

from gair_jax.evaluate import evaluate

if __name__ == "__main__":
  evaluate.define_flags()
  flags.adopt_module_key_flags(evaluate)  # `--help` lists them as this program's flags
  app.run(evaluate.main)
