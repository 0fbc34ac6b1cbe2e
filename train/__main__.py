"""``python -m safe_joint_env.train``."""

from safe_joint_env.train import main

raise SystemExit(main())
