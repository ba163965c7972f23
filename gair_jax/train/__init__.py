"""Training: both stages (`train`), the merge into the deployable model (`merge`) and what they read and write.

`python -m gair_jax.train` runs a stage; `python -m gair_jax.merge` merges two runs.
"""
