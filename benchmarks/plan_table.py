"""The README's task-family table from ``pwkit bench plan --json`` results, one column per run.

Usage:
    python benchmarks/plan_table.py oracle=benchmarks/results/plan_oracle_all_seeds100-109.json \\
        model=benchmarks/results/plan_model_all_seeds100-109.json

Each cell: successes / episodes, median final distance (cm, or rad for ``open_door``), mean
seconds per plan. One row per task, then one per family (median only where its tasks share a
unit).
"""

from __future__ import annotations

import json
import sys

from pwkit.cli.bench import ANGLE_TASKS


def _cell(v: dict, unit: str | None) -> str:
    done = round(v["success_rate"] * v["episodes"])
    med, sec = v.get("final_distance_median"), v.get("plan_seconds_mean")
    dist = "-" if med is None or unit is None else (f"{med:.3f} rad" if unit == "rad" else f"{med * 100:.2f} cm")
    return f"{done}/{v['episodes']}, {dist}, {'-' if sec is None else f'{sec:.1f} s'}"


def table(runs: dict[str, dict]) -> str:
    names = list(runs)
    first = runs[names[0]]
    head = "| task | " + " | ".join(f"{n}: success, median final, s/plan" for n in names) + " |"
    lines = [head, "|" + " --- |" * (1 + len(names))]
    for task in first["tasks"]:
        unit = "rad" if task in ANGLE_TASKS else "cm"
        cells = [_cell(r["tasks"][task], unit) if task in r["tasks"] else "-" for r in runs.values()]
        lines.append(f"| `{task}` | " + " | ".join(cells) + " |")
    for fam, v in first.get("families", {}).items():
        units = {"rad" if t in ANGLE_TASKS else "cm" for t in v["tasks"]}
        unit = units.pop() if len(units) == 1 else None
        cells = [_cell(r["families"][fam], unit) if fam in r.get("families", {}) else "-" for r in runs.values()]
        lines.append(f"| **{fam}** | " + " | ".join(c if c == "-" else f"**{c}**" for c in cells) + " |")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    if not argv or any("=" not in a for a in argv):
        print(__doc__, file=sys.stderr)
        return 2
    runs = {}
    for a in argv:
        name, path = a.split("=", 1)
        with open(path) as f:
            runs[name] = json.load(f)
    print(table(runs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
