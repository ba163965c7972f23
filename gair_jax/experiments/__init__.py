"""The paper's comparisons, one resumable command each: `python -m gair_jax.experiments NAME --workdir DIR`.

`table2` (`gair_jax.experiments.table2`): OpenCOOD-Air against the five V2V
baselines with UAVs as pseudo-vehicles.
`agents` (`gair_jax.experiments.agents`): Table III, the merged model with 1-3 vehicles x 0-2 UAVs.
`pose_noise` (`gair_jax.experiments.pose_noise`): every Table II method's AP against pose noise sigma.
`compression` (`gair_jax.experiments.compression`): Table IV, AP when what each collaborator sends is
compressed 4x to 64x (HEAL's naive compressor).
`ablation` (`gair_jax.experiments.ablation`): Table V, stage 2 with CDSC on / off x SOPT on / off, and the CDSC figure.
`bandwidth` (`gair_jax.experiments.bandwidth`): Where2comm's Table II model at several send thresholds,
AP against the bytes each collaborator sends.
`selection` (`gair_jax.experiments.selection`): the main job's stage-2 settings, chosen on the validate split.
`altitude` (`gair_jax.experiments.altitude`, beyond the paper): ours and HEAL tested on UAVs at 30-70 m,
and ours' stage 2 retrained on a 40-60 m range.
`seeds` (`gair_jax.experiments.seeds`): ours and HEAL trained again with other world and training seeds,
the spread of their AP and whether ours − HEAL keeps its sign.
Every experiment is a `study.Study` (its runs, its rows, its report): it skips
the runs whose outputs already exist, writes `NAME.md` (our numbers beside the
paper's, from `paper.py`, in `tables`' markdown tables), `NAME.json` and a PNG,
and takes its config from `configs/experiments/NAME.py[:tiny]`. A new study is
its module here (a `Study` subclass and a `run(config, workdir)`) and its
config of the same name; `EXPERIMENTS` finds it.
"""

import pathlib

_HERE = pathlib.Path(__file__).resolve().parent
_CONFIGS = _HERE.parents[1] / "configs" / "experiments"
# The studies: every module here with a config of the same name in configs/experiments/ (found, not listed).
EXPERIMENTS = tuple(sorted(p.stem for p in _CONFIGS.glob("*.py") if p.stem != "__init__" and (_HERE / p.name).exists()))
