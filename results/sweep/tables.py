"""Tables, figures and headline of a ``compare --preset full`` folder, without running anything.

Usage: python results/sweep/tables.py FOLDER

FOLDER holds ``runs/`` (finished runs' records: ``metrics.json``, ``progress.csv``, ...).
Writes what ``compare`` writes after its runs (``results.csv``, ``summary.csv``,
``summary.md``, ``headline.md``, the figures), counting only the full preset's planned
runs, and prints how many of them are finished.
"""

import pathlib
import sys

from safe_joint_env.train.compare import Sweep, collect, plot, write_headline, write_tables
from safe_joint_env.train.config import PRESETS


def main() -> None:
    """Write the tables and figures of the folder given on the command line."""
    out = pathlib.Path(sys.argv[1])
    p = PRESETS["full"]
    sweep = Sweep(
        algos=p["algos"], envs=p["envs"], shields=p["shields"], seeds=p["seeds"],
        shield_seeds=p.get("shield_seeds", {}), timesteps=p["timesteps"],
        eval_episodes=p["eval_episodes"],
    )  # fmt: skip
    planned = sweep.configs()
    done = len(collect(out, planned))
    paths = [*write_tables(out, planned), write_headline(out, planned), *plot(out, planned)]
    print(f"{done} of {len(planned)} planned runs finished; wrote {', '.join(map(str, paths))}")


if __name__ == "__main__":
    main()
