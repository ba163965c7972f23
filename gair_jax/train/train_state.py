"""Optimizer, parameter freezing and the train-state pytree.

The train state is a plain dict `{'params', 'batch_stats', 'opt_state', 'step'}`.
Freezing is by top-level parameter group (`docs/model_interface.md`): every
leaf under a name in `config.train.frozen_modules` is labelled `'frozen'` and
gets `optax.set_to_zero()` inside `optax.multi_transform`, so it keeps no Adam
moments and never moves.
"""

from __future__ import annotations

from flax import traverse_util
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax

TRAINABLE = "trainable"
FROZEN = "frozen"


def resolve_schedule_steps(
  train_config: ml_collections.ConfigDict, num_train_examples: int, global_batch_size: int
) -> tuple[int, int]:
  """`(steps_per_epoch, total_steps)` with the config's 0 = derive rule.

  Args:
    train_config: `config.train` (`steps_per_epoch`, `steps`, `epochs`).
    num_train_examples: size of the training split.
    global_batch_size: examples per optimizer step over all devices/hosts.
  """
  steps_per_epoch = train_config.steps_per_epoch or max(num_train_examples // global_batch_size, 1)
  return int(steps_per_epoch), _total_steps(train_config, steps_per_epoch)


def _total_steps(train_config: ml_collections.ConfigDict, steps_per_epoch: int) -> int:
  """`train.steps`, or `epochs * steps_per_epoch` when it is 0."""
  return int(train_config.steps or train_config.epochs * steps_per_epoch)


def lr_decay_steps(train_config: ml_collections.ConfigDict, steps_per_epoch: int) -> list[int]:
  """Steps at which the rate is multiplied by `lr_decay_factor`.

  `lr_decay_fractions` (fractions of the run's total steps), when set, replaces
  `lr_decay_epochs`, so a short schedule keeps its decays when its length changes.
  """
  fractions = tuple(train_config.get("lr_decay_fractions", ()))
  if fractions:
    total = _total_steps(train_config, steps_per_epoch)
    if not all(0.0 < f < 1.0 for f in fractions):
      raise ValueError(f"config.train.lr_decay_fractions must lie in (0, 1), got {fractions}")
    return [max(int(round(f * total)), 1) for f in fractions]
  return [int(e) * steps_per_epoch for e in train_config.lr_decay_epochs]


def learning_rate_schedule(train_config: ml_collections.ConfigDict, steps_per_epoch: int) -> optax.Schedule:
  """MultiStep schedule: `learning_rate` x `lr_decay_factor` at each of `lr_decay_steps`."""
  boundaries = {}
  for step in lr_decay_steps(train_config, steps_per_epoch):
    boundaries[step] = boundaries.get(step, 1.0) * train_config.lr_decay_factor
  return optax.piecewise_constant_schedule(train_config.learning_rate, boundaries)


def check_schedule_matches(
  saved_train: ml_collections.ConfigDict,
  saved_steps_per_epoch: int,
  train_config: ml_collections.ConfigDict,
  steps_per_epoch: int,
  done_steps: int,
  where: str,
) -> None:
  """Raises unless the saved run's rate equals this config's at every step it already took.

  A resumed run then equals a fresh run of the new config: a run may be
  lengthened (more `train.steps` or epochs) while its decays still lie ahead,
  but not once a decay it took would move. Both schedules are evaluated at
  steps `0 .. done_steps - 1`.

  Args:
    saved_train / saved_steps_per_epoch: `config.train` of the checkpoint being resumed, and its epoch length.
    train_config / steps_per_epoch: the same of the config resuming it.
    done_steps: the checkpoint's step.
    where: the checkpoint folder, for the message.
  """
  steps = np.arange(done_steps)
  saved = np.asarray(learning_rate_schedule(saved_train, saved_steps_per_epoch)(steps))
  now = np.asarray(learning_rate_schedule(train_config, steps_per_epoch)(steps))
  differ = np.flatnonzero(~np.isclose(saved, now, rtol=1e-6, atol=0.0))
  if differ.size:
    first = int(differ[0])
    raise ValueError(
      f"{where}: cannot resume at step {done_steps}: config.train's learning-rate schedule differs from the "
      f"saved run's at step {first} ({now[first]:g} now, {saved[first]:g} when it was trained; saved "
      f"learning_rate={saved_train.learning_rate}, steps={saved_train.steps}, epochs={saved_train.get('epochs')}, "
      f"decays at steps {lr_decay_steps(saved_train, saved_steps_per_epoch)} vs now "
      f"{lr_decay_steps(train_config, steps_per_epoch)}). Train in a fresh workdir, or resume with the saved "
      "run's train.steps / lr_decay_* / learning_rate."
    )


def param_labels(params, frozen_modules) -> dict:
  """`'frozen'` / `'trainable'` label per leaf of `params`, from its top-level name."""
  frozen = set(frozen_modules)
  return traverse_util.path_aware_map(lambda path, _: FROZEN if path[0] in frozen else TRAINABLE, params)


def check_frozen_modules(params, frozen_modules) -> None:
  """Raises unless every name in `frozen_modules` is a top-level group of `params`."""
  missing = set(frozen_modules) - set(params)
  if missing:
    raise ValueError(
      f"config.train.frozen_modules names {sorted(missing)}, which the model does not have "
      f"(its parameter groups: {sorted(params)})"
    )


def make_optimizer(frozen_modules, learning_rate) -> optax.GradientTransformation:
  """Adam at `learning_rate` on the trainable groups, `set_to_zero` on the frozen ones.

  `learning_rate` is this step's rate, a scalar: inside the train step it is an argument the host computes from
  `learning_rate_schedule` at each step, so the compiled step does not depend on the schedule (runs of any
  length or decay steps share one program). It enters Adam as a schedule that ignores its count, so the
  optimizer state keeps optax's step count (`ScaleByScheduleState`), as with the schedule inside.
  """
  adam = optax.adam(lambda count: learning_rate)
  frozen = tuple(frozen_modules)
  return optax.multi_transform(
    {TRAINABLE: adam, FROZEN: optax.set_to_zero()}, lambda params: param_labels(params, frozen)
  )


def grad_of_trainable(loss_fn, frozen_modules):
  """`jax.grad(loss_fn, has_aux=True)` taken over the trainable groups of `params` only.

  `loss_fn(params, *args) -> (loss, aux)`; the returned function has the same
  arguments and returns `(grads, aux)` with the tree of `params`, the frozen
  groups' gradients zeros (which `set_to_zero` ignores). Frozen parameters
  are constants of the differentiation: their weight gradients are never
  formed, and the part of the forward that depends on no trainable parameter
  (a frozen encoder feeding a trainable compressor) has no backward at all.
  """
  frozen = set(frozen_modules)

  def grad_fn(params, *args):
    fixed = {k: v for k, v in params.items() if k in frozen}
    trainable = {k: v for k, v in params.items() if k not in frozen}
    grads, aux = jax.grad(lambda t: loss_fn({**fixed, **t}, *args), has_aux=True)(trainable)
    return {k: grads[k] if k in grads else jax.tree.map(jnp.zeros_like, v) for k, v in params.items()}, aux

  return grad_fn


def apply_updates(params, updates, frozen_modules):
  """`params + updates` on trainable groups; frozen groups are returned as they are (bit-identical)."""
  return {
    name: (group if name in frozen_modules else optax.apply_updates(group, updates[name]))
    for name, group in params.items()
  }


def trainable_grad_norm(grads, frozen_modules) -> jax.Array:
  """Global L2 norm of the gradients of the trainable groups only."""
  return optax.tree.norm({k: v for k, v in grads.items() if k not in frozen_modules})


def parameter_groups(params, frozen_modules) -> list[dict]:
  """One row per top-level group: `name`, `count` (scalars), `status`."""
  return [
    {
      "name": name,
      "count": int(sum(np.prod(x.shape) for x in jax.tree.leaves(group))),
      "status": FROZEN if name in frozen_modules else TRAINABLE,
    }
    for name, group in params.items()
  ]


def format_parameter_groups(rows: list[dict]) -> str:
  """The `parameter_groups` rows as a fixed-width text table with a total line."""
  lines = [f"{'group':<14}{'parameters':>14}  status", "-" * 38]
  lines += [f"{r['name']:<14}{r['count']:>14,}  {r['status']}" for r in rows]
  trainable = sum(r["count"] for r in rows if r["status"] == TRAINABLE)
  lines.append("-" * 38)
  lines.append(f"{'total':<14}{sum(r['count'] for r in rows):>14,}  ({trainable:,} trainable)")
  return "\n".join(lines)


def select_state(keep_new: jax.Array, new_state, old_state):
  """`new_state` where `keep_new` (a scalar bool) else `old_state`, leaf by leaf."""
  return jax.tree.map(lambda n, o: jnp.where(keep_new, n, o), new_state, old_state)
