r"""Training of both stages: `python -m gair_jax.train --config configs/stage{1,2}.py[:tiny] --workdir DIR`.

Stage 1 (`configs/stage1.py`) trains the vehicle-only detector from scratch.
Stage 2 (`configs/stage2.py`) starts from the checkpoint in
`config.stage1_workdir` (`gair_jax.train.warm_start.stage2_from_stage1`), freezes
`config.train.frozen_modules` and trains the UAV path. Any run can instead start
from a finished run's variables, `config.train.init_workdir`
(`warm_start.from_run`: every group both models have is copied, the others
start fresh), as Table IV's compressor does from the merged model. A run
resumes from `DIR/checkpoints` first, so re-running the same command after a
crash goes on where the last checkpoint left off (model, optimizer, step and
data position).

Gradients are taken with respect to the trainable groups only: frozen groups
get no weight gradient, and a frozen group upstream of every trainable one
(e.g. the encoders when only the compressor trains) gets no backward pass at all.

Outputs in DIR: `checkpoints/` (orbax), `tb/` (TensorBoard: every loss term,
lr, grad_norm), `metrics.jsonl`, `loss_curves.png` and `summary.json` (final
losses and the parameter-group table, also printed). With
`train.eval_every = N` (`gair_jax.train.validation`) also the validate split's
BEV / 3D AP@0.5 / 0.7 every N steps (TensorBoard `validate/...`,
metrics.jsonl) and `best/` (the best model by `train.best_metric`, with
`best/best.json`; summary `best`), which evaluation, the merge and stage 2
take unless told `latest`.

Parallelism: data parallel over every device, the `jax.pmap` pattern written
as `jax.jit` over a `jax.make_mesh((n,), ('data',))` mesh (pmap is a wrapper
of jit + shard_map in this JAX). The batch is sharded on its leading axis
(`NamedSharding(mesh, P('data'))`), the train state is replicated, and XLA
inserts the gradient all-reduce; BatchNorm means and variances over the batch
axis are therefore global batch statistics, as with one device.
`data.batch_size` is the global batch and must divide by the device count.

Multi-host (docs/multihost.md has the commands): start the same command on
every host with `--config.train.coordinator_address=HOST:PORT` (or the
JAX_COORDINATOR_ADDRESS variable), `--config.train.num_processes=N` and
`--config.train.process_id=I`; setting any of them, or
`--config.train.multihost=True`, calls `jax.distributed.initialize` with
them, and what is unset comes from the cluster where JAX detects one (SLURM,
Open MPI, Kubernetes, TPU pods). CPU processes talk through gloo. Each
process reads only its `batch_size / process_count` rows of every global batch
(`gair_jax.data`: the batches do not depend on the process count) and
`jax.make_array_from_process_local_data` joins them, so N processes x M
devices train exactly as one process with N M devices. Orbax writes
checkpoints collectively (the workdir must be one folder every host sees);
process 0 writes the logs. A process whose step fails, as when a peer dies,
exits with a message naming the last checkpoint; JAX ends a process whose peer
stops answering after `train.heartbeat_timeout_seconds`. Evaluation runs in
one process (`gair_jax.evaluate`).

Stopping: SIGTERM or SIGINT (Ctrl-C) saves a checkpoint at the current step
and exits with status 128 + the signal (`gair_jax.train.preemption`); besides every
`train.checkpoint_every` steps, a checkpoint is written once
`train.checkpoint_minutes` of wall time have passed since the last one.
"""

from __future__ import annotations

import functools
import json
import os
import pathlib
import sys

from absl import app
from absl import flags
from absl import logging
import jax
import jax.numpy as jnp
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P
import ml_collections
from ml_collections import config_flags
import numpy as np
import tqdm

from gair_jax import checkpoint
from gair_jax import data as data_lib
from gair_jax import models
from gair_jax import xla_options
from gair_jax.data import synthetic
from gair_jax.models import convert_weights
from gair_jax.train import losses
from gair_jax.train import mixed_precision
from gair_jax.train import preemption
from gair_jax.train import train_state
from gair_jax.train import training_logs
from gair_jax.train import validation
from gair_jax.train import warm_start

# Compiled init / train-step / forward functions, shared by every run of one
# process with the same model, loss, optimizer and devices (tests, benchmarks).
_COMPILED: dict[str, Compiled] = {}


class Compiled:
  """The jitted functions of one (model, loss, optimizer, mesh)."""

  def __init__(self, config: ml_collections.ConfigDict, mesh: jax.sharding.Mesh):
    self.model = models.build_model(config.model, config.train.frozen_modules)
    self.frozen = tuple(config.train.frozen_modules)
    # The optimizer at a given rate; its state does not depend on the rate (`train_state.make_optimizer`).
    self.optimizer = functools.partial(train_state.make_optimizer, self.frozen)
    self.tx = self.optimizer(0.0)  # for the state's initial value and structure only
    self.replicated = NamedSharding(mesh, P())
    self.batch_sharding = NamedSharding(mesh, P("data"))
    model_config, loss_config = config.model, config.loss
    dtype = mixed_precision.compute_dtype(model_config)

    def init(rng, batch):
      return self.model.init({"params": rng}, batch, train=False)

    dropout_key = jax.random.key(config.seed)

    def loss_fn(params, batch_stats, batch, step):
      # Mixed precision (model.dtype): float32 params and stats in, compute in `dtype`, float32 out.
      compute_params, compute_batch = mixed_precision.cast_inputs(params, batch, dtype)
      # Dropout (the transformer baselines) draws from the seed folded with the step: resumes are exact.
      out, updates = self.model.apply(
        {"params": compute_params, "batch_stats": batch_stats},
        compute_batch,
        train=True,
        mutable=["batch_stats"],
        rngs={"dropout": jax.random.fold_in(dropout_key, step)},
      )
      out, new_stats = mixed_precision.outputs_to_float32((out, updates["batch_stats"]))
      terms = losses.compute_losses(out, batch, model_config, loss_config)
      # SOPT's Δz rides along with the loss terms into the log (not into `total`).
      return terms["total"], ({**terms, **losses.sopt_delta_z(out, batch)}, new_stats)

    self.loss_fn = loss_fn
    grad_fn = train_state.grad_of_trainable(loss_fn, self.frozen)

    def step(state, batch, learning_rate):
      grads, (terms, new_stats) = grad_fn(state["params"], state["batch_stats"], batch, state["step"])
      updates, opt_state = self.optimizer(learning_rate).update(grads, state["opt_state"], state["params"])
      params = train_state.apply_updates(state["params"], updates, self.frozen)
      batch_stats = {k: (v if k in self.frozen else new_stats[k]) for k, v in state["batch_stats"].items()}
      grad_norm = train_state.trainable_grad_norm(grads, self.frozen)
      finite = jnp.isfinite(terms["total"]) & jnp.isfinite(grad_norm)
      new_state = {"params": params, "batch_stats": batch_stats, "opt_state": opt_state, "step": state["step"] + 1}
      # A non-finite step leaves the state as it was; the host stops the run.
      new_state = train_state.select_state(finite, new_state, state)
      return new_state, {**terms, "grad_norm": grad_norm, "finite": finite}

    def forward(variables, batch):
      params, batch = mixed_precision.cast_inputs(variables["params"], batch, dtype)
      return mixed_precision.outputs_to_float32(self.model.apply({**variables, "params": params}, batch, train=False))

    self.init = jax.jit(init, out_shardings=self.replicated, compiler_options=xla_options.RUN_ONCE_COMPILER_OPTIONS)
    self.opt_init = jax.jit(self.tx.init, out_shardings=self.replicated)
    self.step = jax.jit(
      step,
      in_shardings=(self.replicated, self.batch_sharding, self.replicated),
      out_shardings=(self.replicated, self.replicated),
      donate_argnums=0,
      compiler_options=xla_options.compiler_options(config.train.get("xla_optimizations", True)),
    )
    self.forward = jax.jit(forward)
    # The training-mode forward and loss alone (batch statistics, no gradient), and the same with
    # the gradient of the trainable groups (no optimizer): `benchmarks/bench_train_step.py`'s
    # references for the backward's share of a step.
    self.loss = jax.jit(lambda variables, batch: loss_fn(variables["params"], variables["batch_stats"], batch, 0)[0])
    self.gradient = jax.jit(
      lambda variables, batch: grad_fn(variables["params"], variables["batch_stats"], batch, 0)[0]
    )


def compiled_for(config: ml_collections.ConfigDict, mesh: jax.sharding.Mesh) -> Compiled:
  """The cached `Compiled` of this config's model, loss and frozen groups on `mesh` (any schedule: the step's
  learning rate is an argument)."""
  train = config.train
  key = json.dumps(
    {
      "model": checkpoint.config_to_json(config.model),
      "loss": checkpoint.config_to_json(config.loss),
      "seed": config.seed,
      "frozen_modules": list(train.frozen_modules),
      "xla_optimizations": bool(train.get("xla_optimizations", True)),
      "devices": [d.id for d in mesh.devices.flat],
    },
    sort_keys=True,
  )
  if key not in _COMPILED:
    _COMPILED[key] = Compiled(config, mesh)
  return _COMPILED[key]


def learning_rate(schedule, step: int) -> np.float32:
  """The rate of 0-based step `step` under `schedule` (`train_state.learning_rate_schedule`): the train step's
  third argument."""
  return np.float32(schedule(step))


def make_mesh() -> jax.sharding.Mesh:
  """1-D data-parallel mesh over every device of every process.

  The axis is `Auto` (XLA propagates shardings, as under pmap-style data
  parallelism); `Explicit` would ask every model op to state its sharding.
  """
  return jax.make_mesh((jax.device_count(),), ("data",), axis_types=(jax.sharding.AxisType.Auto,))


def global_batch(local_batch: dict, sharding: NamedSharding) -> dict:
  """This process's NumPy batch as one global array per field, sharded on the batch axis."""
  return {k: jax.make_array_from_process_local_data(sharding, np.asarray(v)) for k, v in local_batch.items()}


def training_dataset(config: ml_collections.ConfigDict, start_step: int = 0):
  """`(grain dataset, number of training samples)`: this process's rows of every batch from `start_step` on.

  `config.data.source` picks the data: `'tfds'`, the train split under
  `data.data_dir`; `'synthetic'`, one random batch of the config's shapes
  (`gair_jax.data.synthetic`, one batch an epoch, the same at every step), with
  no dataset on disk.
  """
  if config.data.source == "synthetic":
    return synthetic.synthetic_dataset(config, jax.process_count()), config.data.batch_size
  if config.data.source != "tfds":
    raise ValueError(f"config.data.source is {config.data.source!r}; expected 'tfds' or 'synthetic'")
  source = data_lib.open_split(config.data.data_dir, "train")
  index = data_lib.pipeline.build_index(source, config.data.ego_kind, config.data.all_egos_train)
  required = tuple(config.data.get("train_require_agents", ()))
  if required:  # sample composition: only egos with at least (vehicles, UAVs) in comm range
    index = data_lib.pipeline.require_agents(source, index, config.data.comm_range, *required)
  num_samples = len(index)
  if num_samples == 0:
    raise ValueError(
      f"{config.data.data_dir}: the train split has no sample with a "
      f"{config.data.ego_kind!r} ego (config.data.ego_kind)"
    )
  dataset = data_lib.dataset_from_source(
    source,
    config.data,
    seed=config.seed,
    train=True,
    lidar_range=config.lidar_range,
    num_epochs=None,
    index=index,
    start_batch=start_step,
  )
  return dataset, num_samples


def initialize_distributed(train_config: ml_collections.ConfigDict) -> None:
  """Joins the multi-host run that `train_config` describes (module docstring); nothing for one process.

  Raises:
    ValueError: naming the config fields, when JAX finds no cluster to take
      the unset ones from.
  """
  coordinator = train_config.coordinator_address
  process_id = train_config.process_id if train_config.process_id >= 0 else None
  wanted = train_config.multihost or coordinator or train_config.num_processes or process_id is not None
  if not wanted or jax.distributed.is_initialized():
    return
  jax.config.update("jax_cpu_collectives_implementation", "gloo")
  try:
    jax.distributed.initialize(
      coordinator_address=coordinator or None,
      num_processes=train_config.num_processes or None,
      process_id=process_id,
      heartbeat_timeout_seconds=train_config.heartbeat_timeout_seconds,
    )
  except ValueError as e:
    raise ValueError(
      f"multi-host training: {e} Outside a cluster that JAX detects (SLURM, Open MPI, Kubernetes, TPU), "
      "give every process --config.train.coordinator_address=HOST:PORT (process 0's host; or set "
      "JAX_COORDINATOR_ADDRESS), --config.train.num_processes=N and --config.train.process_id=I "
      "(0 <= I < N); docs/multihost.md"
    ) from e


def load_stage1(config: ml_collections.ConfigDict):
  """`(variables, step)` of `config.stage1_workdir`'s model, or None when the config has none (stage 1).

  The model is the run's best by its validation where it kept one (`checkpoint.model_dir`), the one the
  merge takes its fusion and head from, else its latest checkpoint.
  """
  stage1_workdir = config.get("stage1_workdir")
  if not stage1_workdir:
    return None
  try:
    variables, _, step = checkpoint.load_variables(checkpoint.model_dir(stage1_workdir, "best"))
  except FileNotFoundError as e:
    raise FileNotFoundError(
      f"stage 2 needs a stage-1 checkpoint in config.stage1_workdir={stage1_workdir!r} ({e}); make it with "
      f"`python -m gair_jax.train --config configs/stage1.py:{config.variant} --workdir {stage1_workdir}`"
    ) from e
  return variables, step


def load_init(config: ml_collections.ConfigDict):
  """`(variables, step)` of `config.train.init_workdir`'s checkpoint, or None when the field is ''."""
  init_workdir = config.train.init_workdir
  if not init_workdir:
    return None
  if config.get("stage1_workdir"):
    raise ValueError(
      f"config.train.init_workdir={init_workdir!r} and config.stage1_workdir={config.stage1_workdir!r} are both "
      "set; a run starts from one of them"
    )
  try:
    variables, _, step = checkpoint.load_variables(init_workdir)
  except FileNotFoundError as e:
    raise FileNotFoundError(
      f"config.train.init_workdir={init_workdir!r} holds no finished run to start from ({e})"
    ) from e
  return variables, step


def initial_variables(
  compiled: Compiled, config: ml_collections.ConfigDict, batch: dict, stage1=None, init=None
) -> tuple[dict, dict]:
  """Fresh variables, warm-started from `stage1` or `init` (`(variables, step)`) if given; returns `(variables, report)`.

  `stage1` is stage 2's start (`config.stage1_workdir`); `init` is
  `config.train.init_workdir`'s (`load_init`). Without either, a
  `config.model.image_trunk_init` folder (`gair_jax.models.convert_weights`)
  gives the camera encoders' image trunks their converted (ImageNet) weights.
  """
  variables = compiled.init(jax.random.key(config.seed), batch)
  variables = {"params": variables["params"], "batch_stats": variables.get("batch_stats", {})}
  train_state.check_frozen_modules(variables["params"], compiled.frozen)
  if init is not None:
    variables, report = warm_start.from_run(jax.device_get(variables), init[0], config.train.init_workdir)
    report["init_workdir"], report["init_step"] = str(config.train.init_workdir), init[1]
    return jax.device_put(variables, compiled.replicated), report
  if stage1 is None:
    trunk_init = config.model.get("image_trunk_init", "")
    if not trunk_init:
      return variables, {}
    trunk = convert_weights.load_trunk_variables(trunk_init)
    variables, report = warm_start.with_image_trunk(jax.device_get(variables), trunk, trunk_init)
    return jax.device_put(variables, compiled.replicated), report
  variables, report = warm_start.stage2_from_stage1(jax.device_get(variables), stage1[0], config.stage1_workdir)
  report["stage1_step"] = stage1[1]
  return jax.device_put(variables, compiled.replicated), report


def abstract_state(compiled: Compiled, config: ml_collections.ConfigDict, batch: dict) -> dict:
  """Shapes, dtypes and (replicated) shardings of the train state, without running or compiling init."""

  def init_state(rng):
    variables = compiled.model.init({"params": rng}, batch, train=False)
    return {
      "params": variables["params"],
      "batch_stats": variables.get("batch_stats", {}),
      "opt_state": compiled.tx.init(variables["params"]),
      "step": jnp.zeros((), jnp.int32),
    }

  shapes = jax.eval_shape(init_state, jax.random.key(config.seed))
  return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=compiled.replicated), shapes)


def train(config: ml_collections.ConfigDict, workdir) -> dict:
  """Runs (or resumes) one training stage in `workdir`; returns the summary dict."""
  initialize_distributed(config.train)
  workdir = pathlib.Path(workdir)
  mesh = make_mesh()
  if config.data.batch_size % jax.device_count():
    raise ValueError(
      f"config.data.batch_size={config.data.batch_size} is not divisible by the {jax.device_count()} devices"
    )
  validation.check_config(config)
  manager = checkpoint.make_manager(workdir, config.train.max_to_keep)
  resuming = manager.latest_step() is not None
  init = None if resuming else load_init(config)
  stage1 = None if resuming else load_stage1(config)
  dataset, num_samples = training_dataset(config, manager.latest_step() or 0)
  steps_per_epoch, total_steps = train_state.resolve_schedule_steps(config.train, num_samples, config.data.batch_size)
  compiled = compiled_for(config, mesh)
  schedule = train_state.learning_rate_schedule(config.train, steps_per_epoch)
  data_iter = data_lib.iterate(dataset)
  start_position = data_iter.get_state()
  first_batch = global_batch(next(data_iter), compiled.batch_sharding)
  data_iter.set_state(start_position)

  if resuming:
    saved = checkpoint.saved_config(manager)
    saved_steps_per_epoch, _ = train_state.resolve_schedule_steps(saved.train, num_samples, saved.data.batch_size)
    train_state.check_schedule_matches(
      saved.train, saved_steps_per_epoch, config.train, steps_per_epoch, manager.latest_step(), manager.directory
    )
    state = checkpoint.restore_train_state(manager, abstract_state(compiled, config, first_batch))
    warm_report = {}
  else:
    variables, warm_report = initial_variables(compiled, config, first_batch, stage1, init)
    state = {
      **variables,
      "opt_state": compiled.opt_init(variables["params"]),
      "step": jax.device_put(jnp.zeros((), jnp.int32), compiled.replicated),
    }
  start_step = int(state["step"])
  groups = train_state.parameter_groups(state["params"], compiled.frozen)

  log = training_logs.TrainingLog(workdir, enabled=jax.process_index() == 0)
  eval_every = int(config.train.eval_every)
  validator = validation.Validator(config, compiled.replicated) if eval_every else None
  wanted, best = validation.criterion(config), checkpoint.best_record(workdir)
  last_metrics, last_saved = {}, manager.latest_step()
  cost = training_logs.TrainingCost(workdir, resuming, enabled=jax.process_index() == 0)
  clock = preemption.CheckpointClock(config.train.checkpoint_minutes)
  with (
    preemption.StopRequests() as stop,
    tqdm.tqdm(
      total=total_steps, initial=start_step, desc=f"stage {config.get('stage', '?')}", disable=jax.process_index() > 0
    ) as progress,
  ):
    for step in range(start_step, total_steps):
      try:
        batch = global_batch(next(data_iter), compiled.batch_sharding)
        state, metrics = compiled.step(state, batch, learning_rate(schedule, step))
        finite = bool(metrics["finite"])
        if step == start_step:
          clock.restart()  # the first step is mostly compilation, not work that a crash would lose
        stopping, time_due = preemption.agree((stop.requested, clock.due()))
      except Exception as error:  # re-raised, with the way out when multi-host
        if jax.process_count() == 1:
          raise
        raise preemption.PeerFailure(step + 1, error, manager.latest_step(), manager.directory) from error
      if not finite:
        raise FloatingPointError(
          f"non-finite loss or gradient at step {step + 1} "
          f"({ {k: float(v) for k, v in jax.device_get(metrics).items()} }); stopped without saving it. "
          f"The last good checkpoint is step {manager.latest_step()} in {manager.directory}."
        )
      done = step + 1
      every_step = done <= config.train.get("log_every_step_until", 0)  # stage 2: SOPT's Δz while it learns
      if every_step or done % config.train.log_every == 0 or done == total_steps or stopping:
        last_metrics = {k: float(v) for k, v in jax.device_get(metrics).items() if k != "finite"}
        last_metrics["lr"] = float(learning_rate(schedule, step))
        log.write(done, last_metrics)
        progress.set_postfix(loss=f"{last_metrics['total']:.4f}")
      if validator is not None and (done % eval_every == 0 or done == total_steps) and not stopping:
        scores = validator({"params": state["params"], "batch_stats": state["batch_stats"]})
        log.write(done, scores, prefix=validation.PREFIX)
        if validation.is_better(scores, best, wanted):
          best = validation.best_record(scores, wanted)
          checkpoint.save_best(workdir, state, config, best)
          best = checkpoint.best_record(workdir)
        progress.write(f"step {done} {validation.PREFIX}: " + ", ".join(f"{k}={v:.4f}" for k, v in scores.items()))
      if done % config.train.checkpoint_every == 0 or done == total_steps or time_due or stopping:
        checkpoint.save_train_state(manager, state, config)
        cost.save()
        last_saved = done
        clock.restart()
      progress.update(1)
      if stopping and done < total_steps:
        manager.close()
        log.close()
        raise preemption.TrainingInterrupted(stop.signal_number, done, manager.directory)
  manager.close()
  cost_totals = cost.save()

  summary = {
    "stage": config.get("stage"),
    "variant": config.variant,
    "steps": int(state["step"]),
    "steps_per_epoch": steps_per_epoch,
    "devices": jax.device_count(),
    "checkpoint_step": last_saved,
    # wall_seconds, cpu_seconds, processes: the training's cost over every process that ran it (resumes
    # included; `training_logs.TrainingCost`); CPU seconds do not change with pauses or other jobs.
    **cost_totals,
    "final_metrics": last_metrics,
    "parameter_groups": groups,
    "warm_start": warm_report,
    "best": best if eval_every else None,
  }
  log.finish(summary, train_state.format_parameter_groups(groups))
  return summary


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  logging.set_verbosity(logging.WARNING)  # orbax logs every file it writes at INFO
  try:
    train(flags.FLAGS.config, flags.FLAGS.workdir)
  except FileNotFoundError as error:  # missing dataset or stage-1 checkpoint: the message says what to run
    print(f"error: {error}", file=sys.stderr)
    sys.exit(2)
  except preemption.TrainingInterrupted as stopped:
    print(stopped, file=sys.stderr)
    sys.exit(stopped.exit_code)
  except preemption.PeerFailure as error:
    # Exits at once: a normal exit would wait in jax.distributed's shutdown barrier for the dead peer.
    print(f"error: {error}", file=sys.stderr, flush=True)
    sys.stdout.flush()
    os._exit(3)


def define_flags() -> None:
  """The command's flags; only `python -m gair_jax.train` defines them, so importing this module defines none."""
  config_flags.DEFINE_config_file(
    "config",
    None,
    "Training config file: configs/stage1.py or stage2.py, with a variant after a colon (full, small, tiny; "
    "e.g. configs/stage1.py:tiny); override any field with --config.FIELD=VALUE (--config.train.steps=100).",
    lock_config=True,
  )
  flags.DEFINE_string("workdir", None, "Run directory: checkpoints, logs, summary.")
  flags.mark_flags_as_required(["config", "workdir"])
