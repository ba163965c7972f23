"""`python -m gair_jax.train --config configs/stage{1,2}.py[:tiny] --workdir DIR`: see `gair_jax.train.train`."""

from absl import app
from absl import flags

from gair_jax.train import train

if __name__ == "__main__":
  train.define_flags()
  flags.adopt_module_key_flags(train)  # `--help` lists them as this program's flags
  app.run(train.main)
