r"""A whole workdir carried to another machine: what resuming it needs, without the data it makes again.

  python -m gair_jax.experiments.carry_workdir pack WORKDIR DEST    # after the study stopped (SIGTERM saves)
  python -m gair_jax.experiments.carry_workdir unpack DEST WORKDIR  # on the next machine, then run the study again

`pack` copies every file of WORKDIR to DEST (replaced whole, through
``DEST.tmp``) except what the study makes again or what resuming does not
read: folders named ``raw`` or ``tfds`` at any depth (the generated scenes and
their build: byte for byte the same from the seed), TensorBoard's ``tb``
folders (`metrics.jsonl` holds the same numbers), unfinished saves
(``*.tmp``, orbax's ``*.orbax-checkpoint-tmp*``), and in every
``checkpoints`` folder all but its latest finished checkpoint. It writes
``DEST/CARRIED.json`` (the workdir, file count and bytes).

`unpack` copies DEST's files into WORKDIR and refuses, naming the file, to
overwrite one that is there already, so a workdir's own newer progress is never
replaced by an older copy. Running the study's command again then makes the
data, skips every finished step and resumes each training at its carried
checkpoint (the input pipeline is positioned by the step).

One baseline of Table II carries itself on a signal (`carry`); this is the
same for every study's whole workdir.
"""

from __future__ import annotations

import json
import pathlib
import shutil
import sys

from gair_jax.experiments import carry

MANIFEST = "CARRIED.json"
REGENERATED = ("raw", "tfds")  # folders that the study makes again from its seed, at any depth
LEFT_OUT = ("tb",)  # TensorBoard event folders: metrics.jsonl keeps the same numbers


def _unfinished(name: str) -> bool:
  return name.endswith(".tmp") or ".orbax-checkpoint-tmp" in name


def carried_files(workdir) -> list[pathlib.Path]:
  """The files of ``workdir`` that `pack` copies, relative to it, sorted."""
  workdir = pathlib.Path(workdir)
  latest: dict[pathlib.Path, pathlib.Path | None] = {}
  kept = []
  for path in sorted(workdir.rglob("*")):
    relative = path.relative_to(workdir)
    parts = relative.parts
    if not path.is_file() or any(p in REGENERATED or p in LEFT_OUT or _unfinished(p) for p in parts):
      continue
    if "checkpoints" in parts[:-1]:
      at = parts.index("checkpoints")
      run_dir = workdir.joinpath(*parts[:at])
      if run_dir not in latest:
        latest[run_dir] = carry.latest_checkpoint(run_dir)
      newest = latest[run_dir]
      if newest is None or len(parts) < at + 3 or parts[at + 1] != newest.name:
        continue
    kept.append(relative)
  return kept


def pack(workdir, dest) -> dict:
  """Copies `carried_files` of ``workdir`` to ``dest`` (replacing it whole); returns the manifest."""
  workdir, dest = pathlib.Path(workdir), pathlib.Path(dest)
  if not workdir.is_dir():
    raise FileNotFoundError(f"{workdir}: no such workdir to carry")
  tmp = dest.with_name(dest.name + ".tmp")
  shutil.rmtree(tmp, ignore_errors=True)
  tmp.mkdir(parents=True)
  size = 0
  relatives = carried_files(workdir)
  for relative in relatives:
    (tmp / relative).parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(workdir / relative, tmp / relative)
    size += (workdir / relative).stat().st_size
  manifest = {"workdir": str(workdir), "files": len(relatives), "bytes": size}
  (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
  shutil.rmtree(dest, ignore_errors=True)
  tmp.replace(dest)
  return manifest


def unpack(dest, workdir) -> int:
  """Copies the carried files of ``dest`` into ``workdir``; returns their number.

  Raises:
    FileNotFoundError: ``dest`` has no `MANIFEST` (not made by `pack`).
    FileExistsError: a carried file is in ``workdir`` already (nothing is copied then).
  """
  dest, workdir = pathlib.Path(dest), pathlib.Path(workdir)
  if not (dest / MANIFEST).exists():
    raise FileNotFoundError(f"{dest / MANIFEST}: missing; {dest} was not written by `carry_workdir pack`")
  relatives = [p.relative_to(dest) for p in sorted(dest.rglob("*")) if p.is_file() and p.name != MANIFEST]
  there = [r for r in relatives if (workdir / r).exists()]
  if there:
    raise FileExistsError(
      f"{workdir / there[0]}: already there ({len(there)} carried file(s) are); unpack {dest} into a workdir "
      "without these runs (its own progress would be replaced by the carried copy)"
    )
  for relative in relatives:
    (workdir / relative).parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(dest / relative, workdir / relative)
  return len(relatives)


def main(argv: list[str]) -> None:
  if len(argv) != 3 or argv[0] not in ("pack", "unpack"):
    raise SystemExit("usage: python -m gair_jax.experiments.carry_workdir {pack WORKDIR DEST | unpack DEST WORKDIR}")
  if argv[0] == "pack":
    manifest = pack(argv[1], argv[2])
    print(f"carried {manifest['files']} files ({manifest['bytes'] / 1e6:.1f} MB) of {argv[1]} to {argv[2]}")
  else:
    print(f"unpacked {unpack(argv[1], argv[2])} files of {argv[1]} into {argv[2]}")


if __name__ == "__main__":
  main(sys.argv[1:])
