"""``python -m safe_joint_env.train``.

``python -m`` puts the current folder first on ``sys.path``: a file there named like a
module the CLI imports later (``yaml.py``, ``torch.py``) would shadow it. The folder is
moved to the end, so installed packages win and a user's own module there (named with
``--gym-packages``) still imports. The console script ``safe-joint-env`` never has it.
"""

import os
import sys

if sys.path and sys.path[0] in ("", os.getcwd()):
    sys.path.append(sys.path.pop(0))

from safe_joint_env.train import main

raise SystemExit(main())
