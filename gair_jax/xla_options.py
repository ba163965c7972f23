"""XLA compiler options for programs that run once or a few times.

XLA's optimisation passes cost far more than they save for a program that runs
once (the variables' init) or a few hundred times on a tiny config (tests, the
tiny demo). On 2 CPU cores the tiny model's init compiles in 22 s with them,
4.8 s without; its stage-1 train step in 27.5 s with them (0.18 s a step),
13.8 s without (0.38 s a step), both measured with another job beside them.
"""

RUN_ONCE_COMPILER_OPTIONS = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def compiler_options(xla_optimizations: bool) -> dict | None:
  """`jax.jit`'s `compiler_options`: None (XLA's defaults) when optimising, else `RUN_ONCE_COMPILER_OPTIONS`."""
  return None if xla_optimizations else RUN_ONCE_COMPILER_OPTIONS
