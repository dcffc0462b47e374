"""Regenerate the supported-tasks table of docs/tasks.md from what the task tests measured.

    MIRRORGEN_TASKS_REPORT=/tmp/tasks.json .venv/bin/python -m pytest tests/test_mimicgen_tasks.py
    .venv/bin/python scripts/gen_tasks_table.py /tmp/tasks.json

The report is written by tests/conftest.py at the end of a session (``RESULTS``: per task the
replay errors, the sensor check, the success rates). The table replaces the text between the
``<!-- tasks-table -->`` markers of docs/tasks.md.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

DOC = Path(__file__).resolve().parent.parent / "docs" / "tasks.md"
START, END = "<!-- tasks-table:start -->", "<!-- tasks-table:end -->"


def _row(task: str, r: dict) -> str:
    post = r.get("replay_post_contact_mm")
    replay = (f"{r['replay_pre_contact_mm']:.3f} mm / {'no contact' if post is None else f'{post:.3f} mm'}"
              if "replay_pre_contact_mm" in r else "not run")
    sensors = (f"{r['sensor_keys']} keys, worst {r['sensor_worst']:.0e}" if "sensor_keys" in r else "not run")
    success = (f"{r['source_success']:.0%} -> {r['twin_success']:.0%}" if "twin_success" in r else "no solver")
    if "pushed_cm" in r:  # PushPolicy: the least push of each body over sources and twins
        twin = r.get("twin_pushed_cm", {})
        pushed = ", ".join(f"{b} {v:.1f} / {twin.get(b, float('nan')):.1f} cm" for b, v in r["pushed_cm"].items())
        heavy = f"; not pushed: {', '.join(r['not_pushed'])} (> 2 kg)" if r.get("not_pushed") else ""
        success = f"no solver; pushed, sources / twins replayed: {pushed}{heavy}"
    derived = ", ".join(k.split("/", 1)[1] for k in r.get("derived_keys", [])) or "-"
    return (f"| {task} | {r.get('demos', '?')} ({r.get('solver', '?')}) | {replay} | {sensors} | {success} "
            f"| {derived} |")


def table(report: dict) -> str:
    lines = ["| task | demos | (1) twin replayed vs reflected source, before / 20 steps after first contact | "
             "(2) low-dim keys vs robosuite on the twin's states | (3) success, sources as recorded -> twins replayed | "
             "keys identified from the scene besides obs/object |",
             "|---|---|---|---|---|---|"]
    lines += [_row(task, r) for task, r in sorted(report.items())]
    return "\n".join(lines)


def main(path: str) -> None:
    report = json.loads(Path(path).read_text())
    text = DOC.read_text()
    if START not in text or END not in text:
        raise SystemExit(f"error: {DOC} has no {START} ... {END} markers")
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    DOC.write_text(f"{head}{START}\n{table(report)}\n{END}{tail}")
    print(f"wrote {len(report)} tasks to {DOC}")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit("usage: gen_tasks_table.py REPORT.json")
    main(sys.argv[1])
