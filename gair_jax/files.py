"""Small file helpers shared by training, evaluation, the demo and the studies.

A file that another process (or a rerun) reads to decide what is done, such as a
run's ``summary.json``, is written to a temporary name beside it and renamed
over it, so a reader never sees half of it.
"""

from __future__ import annotations

import json
import os
import pathlib


def write_text_atomic(path: str | os.PathLike, text: str) -> pathlib.Path:
  """Writes ``text`` to ``path`` (creating its folder) through a temporary file and a rename; returns the path."""
  path = pathlib.Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  tmp = path.with_name(path.name + ".tmp")
  tmp.write_text(text)
  tmp.replace(path)
  return path


def write_json_atomic(path: str | os.PathLike, data, indent: int = 2) -> pathlib.Path:
  """Writes ``data`` as JSON (``indent``, a final newline) with `write_text_atomic`; returns the path."""
  return write_text_atomic(path, json.dumps(data, indent=indent) + "\n")
