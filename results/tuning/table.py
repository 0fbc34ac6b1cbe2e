"""Print the table of results/tuning/<study>/runs as Markdown rows (the .md's table).

Usage: python results/tuning/table.py results/tuning/hold_target/runs
"""

import json
import pathlib
import sys

import yaml

COLUMNS = (
    "algo", "env", "seed", "steps", "episode ends", "stop speed", "success bonus", "effort weight",
    "shield projection / penalty", "other overrides", "reward", "success (own setting)",
    "hold: success at the final step", "hold: within 5 cm at some step",
    "episodes with a violation", "adversarial success", "adversarial violations", "run",
)  # fmt: skip


def overrides(hyperparams: dict) -> str:
    """The CLI's hyperparameter overrides other than the shield's projection and penalty."""
    own = ("shield_projection", "shield_intervention_penalty")  # a column of their own
    keep = {k: v for k, v in hyperparams.items() if k not in own}
    return ", ".join(f"{k}={v}" for k, v in sorted(keep.items())) or "-"


def row(run: pathlib.Path) -> list[str]:
    """One run folder's cells, from its ``metrics.json`` and ``config.yaml``."""
    m = json.loads((run / "metrics.json").read_text())
    c = yaml.safe_load((run / "config.yaml").read_text())
    kw = c["env_kwargs"]
    ends = "no"
    if kw.get("terminate_on_success"):
        k = kw.get("success_steps", 1)
        what = "arrival" if kw.get("stop_speed") else "success"
        ends = f"at the first {what}" if k == 1 else f"after {k} in a row ({what})"
    own = m["eval"]["success_rate"] if kw.get("terminate_on_success") else "-"
    return [
        c["algo"], c["env_id"].split("/")[-1], str(c["seed"]), str(c["n_timesteps"]), ends,
        str(kw.get("stop_speed", "-")), f"{float(kw.get('success_bonus', 1.0)):g}",
        str(kw.get("effort_weight", 0.01)),
        f"{c['shield_projection']} / {c['shield_intervention_penalty']}",
        overrides(c["hyperparams"]),
        kw.get("reward_type", "dense"), str(own),
        str(m["eval_hold"]["success_rate"]), str(m["eval_hold"]["success_any_rate"]),
        str(m["eval"]["violation_episode_rate"]),
        str(m["eval_adversarial"]["success_rate"]),
        str(m["eval_adversarial"]["violation_episode_rate"]), run.name,
    ]  # fmt: skip


def main() -> None:
    """Print the header and one row per finished run of the folder ``sys.argv[1]``."""
    runs = sorted(p for p in pathlib.Path(sys.argv[1]).iterdir() if (p / "metrics.json").exists())
    print("| " + " | ".join(COLUMNS) + " |")
    print("|" + "---|" * len(COLUMNS))
    for r in runs:
        print("| " + " | ".join(row(r)) + " |")


if __name__ == "__main__":
    main()
