"""``python -m safe_joint_env.train``.

``python -m`` puts the current folder first on ``sys.path``, and Python imports this
package (numpy, numba, which imports yaml, gymnasium) from there before this file runs:
a ``numpy.py`` in the folder is run. What the CLI imports after this point (torch,
stable_baselines3, a ``--gym-packages`` module named like an installed one) comes from
the installation: the folder is moved to the end of ``sys.path`` (a user's own module
there still imports). From an untrusted folder use the console script
``safe-joint-env``, or ``python -P -m safe_joint_env.train``: neither puts the folder on
``sys.path``.
"""

import os
import sys

if sys.path and sys.path[0] in ("", os.getcwd()):
    sys.path.append(sys.path.pop(0))

from safe_joint_env.train import main

raise SystemExit(main())
