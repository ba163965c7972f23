"""Where a whole-suite run's time went, per xdist worker: ``GAIR_TEST_TIMELINE=FILE pytest -q``, then

  python benchmarks/suite_timeline.py FILE [--top 12]

Prints, for each worker, when it started and finished its last test, its busy
seconds (setup to teardown of its tests) and idle seconds between them, and its
heaviest modules; then the whole run's span. A worker that finishes long before
the other shows the split of work, not the amount of it, is what to change.
Nothing is asserted.
"""

from __future__ import annotations

import argparse
import collections
import json
import pathlib


def load(path: pathlib.Path) -> list[dict]:
  """The timeline's records (`tests/conftest.py` writes one JSON line per test)."""
  records = []
  for number, line in enumerate(path.read_text().splitlines(), 1):
    try:
      record = json.loads(line)
      records.append({k: record[k] for k in ("worker", "test", "start", "end")})
    except (json.JSONDecodeError, KeyError, TypeError) as error:
      raise SystemExit(f"{path}: line {number} is not a timeline record ({error})") from None
  if not records:
    raise SystemExit(f"{path}: no records (was the suite run with GAIR_TEST_TIMELINE={path}?)")
  return records


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("timeline", type=pathlib.Path)
  parser.add_argument("--top", type=int, default=8, help="modules listed per worker")
  args = parser.parse_args()
  records = load(args.timeline)
  origin = min(r["start"] for r in records)
  span = max(r["end"] for r in records) - origin
  by_worker = collections.defaultdict(list)
  for record in records:
    by_worker[record["worker"]].append(record)
  for worker, own in sorted(by_worker.items()):
    own.sort(key=lambda r: r["start"])
    busy = sum(r["end"] - r["start"] for r in own)
    first, last = own[0]["start"] - origin, own[-1]["end"] - origin
    modules = collections.Counter()
    for r in own:
      modules[r["test"].split("::")[0]] += r["end"] - r["start"]
    print(
      f"{worker}: {len(own)} tests, {first:.0f} s to {last:.0f} s, busy {busy:.0f} s, idle {last - first - busy:.0f} s"
    )
    for module, seconds in modules.most_common(args.top):
      print(f"  {seconds:7.0f} s  {module}")
  print(f"span {span:.0f} s ({span / 60:.1f} min) over {len(by_worker)} worker(s), {len(records)} tests")


if __name__ == "__main__":
  main()
