"""The first trial of a DNN on held-out tasks as earlier runs are added to its training (issue 27, part 2).

    python scripts/experience_curve.py TABLE (--held-out TASK [--held-out TASK ...] | --leave-one-out)
        [--counts 0,2,5,10] [--method NAME] [--stage NAME] [--out DIR]

TABLE is a task table that `reflearn tasks TABLE` has run (its runs in DIR, default results/tasks_<stem>), and
NAME (default: the first) one of its [table] from_other_tasks methods, on one stage (default: the first). The
pool is the table's tasks that are neither changed tasks nor held out.

--held-out: for each count k of --counts, NAME is trained with the kept iterations of the first k tasks of the
pool (in the table's order) and its first trial is run on every held-out task, in DIR/<stage>/<task> + k runs/.
Prints a markdown table: k, then the first-trial e_rms [nm] of each held-out task.

--leave-one-out: every task of the pool is held out in turn, NAME trained with k of the other tasks' runs (the
first k of the others in an order drawn once per task, seeded by its place in the table), in DIR/<stage>/<task>
+ k others/. Prints the first-trial e_rms [nm] of each task per k, and per k the geometric mean of the ratio to
the first count's (k = 0: the DNN without earlier runs) and on how many tasks it is lower. A finished run folder
is kept, so a rerun only prints; k = 0 is the DNN without earlier runs.
"""
import argparse
import math
import sys
from pathlib import Path

import numpy as np

from reflearn.master import run_scenario
from reflearn.results import RunFolder
from reflearn.tools.sweep import is_finished
from reflearn.tools.tasks import case, read_table


def first_trial(folder: Path, method: str) -> float:
    return RunFolder(folder).read_metrics().methods[method].iterations[0].e_rms


def _run(args, data, task, stage, out, method, runs, label) -> float:
    """The first-trial e_rms [nm] of `method` on `task` trained with the runs of the tasks `runs`."""
    resolved, folder = case(Path(args.table), data, task, stage, out, [method], [task["name"], *runs], label=label)
    if not is_finished(folder, resolved):
        print(f"{task['name']} with {len(runs)} runs: training and running", file=sys.stderr)
        run_scenario(resolved, file=args.table, quiet=True)
    return first_trial(folder, method) * 1e3


def _held_out_curve(args, data, by_name, pool, counts, stage, out, method) -> None:
    rows = []
    for k in counts:
        errors = [_run(args, data, by_name[n], stage, out, method, pool[:k], f" + {k} runs") for n in args.held_out]
        rows.append(f"| {k} | " + " | ".join(f"{e:.3g}" for e in errors) + " |")
    print(f"First trial of {method} on {stage['name']}, e_rms [nm], with the kept iterations of the first k of: "
          f"{', '.join(pool)}\n")
    print("| runs added | " + " | ".join(args.held_out) + " |\n|---" + "|---" * len(args.held_out) + "|")
    print("\n".join(rows))


def _leave_one_out_curve(args, data, by_name, pool, counts, stage, out, method) -> None:
    errors = {}
    for i, name in enumerate(pool):
        others = [pool[j] for j in np.random.default_rng(i).permutation(len(pool)) if pool[j] != name]
        errors[name] = [_run(args, data, by_name[name], stage, out, method, others[:k], f" + {k} others")
                        for k in counts]
    print(f"First trial of {method} on {stage['name']}, e_rms [nm], each task trained with the kept iterations of "
          f"k of the other {len(pool) - 1} tasks' runs\n")
    print("| task | " + " | ".join(f"k = {k}" for k in counts) + " |\n|---" + "|---" * len(counts) + "|")
    for name, e in errors.items():
        print(f"| {name} | " + " | ".join(f"{v:.3g}" for v in e) + " |")
    ratios = np.array([[v / e[0] for v in e] for e in errors.values()])     # against the first count's
    print(f"| geometric mean against k = {counts[0]} | "
          + " | ".join(f"{math.exp(np.mean(np.log(r))):.3f}" for r in ratios.T) + " |")
    print(f"| tasks lower than at k = {counts[0]} | " + " | ".join(f"{int(np.sum(r < 1))} of {len(r)}"
                                                             for r in ratios.T) + " |")


def main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("table")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--held-out", action="append", help="a task of the table, never trained on")
    which.add_argument("--leave-one-out", action="store_true", help="every task of the pool held out in turn")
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
    held_out = args.held_out or []
    if missing := [n for n in held_out if n not in by_name]:
        p.error(f"--held-out: no task named {', '.join(map(repr, missing))}")
    pool = [t["name"] for t in tasks if "source" not in t and t["name"] not in held_out]
    counts = [int(c) for c in args.counts.split(",")]
    most = len(pool) - 1 if args.leave_one_out else len(pool)
    if any(not 0 <= c <= most for c in counts):
        p.error(f"--counts: each between 0 and {most} (the other tasks neither held out nor changed)")
    curve = _leave_one_out_curve if args.leave_one_out else _held_out_curve
    curve(args, data, by_name, pool, counts, stage, out, method)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
