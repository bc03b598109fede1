"""The first trial of a DNN on held-out tasks as earlier runs are added to its training (issue 27, part 2).

    python scripts/experience_curve.py TABLE --held-out TASK [--held-out TASK ...] [--counts 0,2,5,10]
        [--method NAME] [--stage NAME] [--out DIR]

TABLE is a task table that `reflearn tasks TABLE` has run (its runs in DIR, default results/tasks_<stem>), and
NAME (default: the first) one of its [table] from_other_tasks methods. For each count k of --counts, NAME is
trained with the kept iterations of the first k tasks of the table that are neither held out nor changed tasks
(in the table's order), on one stage (default: the first), and its first trial is run on every held-out task,
in DIR/<stage>/<task> + k runs/ (a finished one is kept, so a rerun only prints). k = 0 is the DNN without
earlier runs. Prints a markdown table: k, then the first-trial e_rms [nm] of each held-out task.
"""
import argparse
import sys
from pathlib import Path

from reflearn.master import run_scenario
from reflearn.results import RunFolder
from reflearn.tools.sweep import is_finished
from reflearn.tools.tasks import case, read_table


def first_trial(folder: Path, method: str) -> float:
    return RunFolder(folder).read_metrics().methods[method].iterations[0].e_rms


def main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("table")
    p.add_argument("--held-out", action="append", required=True, help="a task of the table, never trained on")
    p.add_argument("--counts", default="0,2,5,10", help="how many of the other tasks' runs to add, comma-separated")
    p.add_argument("--method", default=None)
    p.add_argument("--stage", default=None)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    data, table, tasks, stages = read_table(args.table)
    out = Path(args.out or Path("results") / f"tasks_{Path(args.table).stem}")
    method = args.method or (table.get("from_other_tasks") or [None])[0]
    if method not in table.get("from_other_tasks", []):
        p.error(f"--method: {method!r} is not one of the table's [table] from_other_tasks")
    stage = next((s for s in stages if args.stage in (None, s["name"])), None)
    if stage is None:
        p.error(f"--stage: no stage named {args.stage!r}")
    by_name = {t["name"]: t for t in tasks}
    if missing := [n for n in args.held_out if n not in by_name]:
        p.error(f"--held-out: no task named {', '.join(map(repr, missing))}")
    pool = [t["name"] for t in tasks if "source" not in t and t["name"] not in args.held_out]
    counts = [int(c) for c in args.counts.split(",")]
    if any(not 0 <= c <= len(pool) for c in counts):
        p.error(f"--counts: each between 0 and {len(pool)} (the tasks neither held out nor changed)")
    rows = []
    for k in counts:
        errors = []
        for name in args.held_out:
            resolved, folder = case(Path(args.table), data, by_name[name], stage, out, [method],
                                    [name, *pool[:k]], label=f" + {k} runs")
            if not is_finished(folder, resolved):
                print(f"{name} with {k} runs: training and running", file=sys.stderr)
                run_scenario(resolved, file=args.table, quiet=True)
            errors.append(first_trial(folder, method) * 1e3)
        rows.append(f"| {k} | " + " | ".join(f"{e:.3g}" for e in errors) + " |")
    print(f"First trial of {method} on {stage['name']}, e_rms [nm], with the kept iterations of the first k of: "
          f"{', '.join(pool)}\n")
    print("| runs added | " + " | ".join(args.held_out) + " |\n|---" + "|---" * len(args.held_out) + "|")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
