"""`python -m gair_jax.merge --stage1 S1 --stage2 S2 --out DIR`: stage 3, see `gair_jax.train.merge`."""

from absl import app
from absl import flags

from gair_jax.train import merge

if __name__ == "__main__":
  merge.define_flags()
  flags.adopt_module_key_flags(merge)  # `--help` lists them as this program's flags
  app.run(merge.main)
