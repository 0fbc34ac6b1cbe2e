"""Collection settings for the whole tree: mjlab's modules only where mjlab is installed.

``safe_joint_env/mjlab`` imports mjlab, which lives in its own venv (``make install-mjlab``);
the doctest collection of ``safe_joint_env`` skips it elsewhere.
"""

import importlib.util

collect_ignore = [] if importlib.util.find_spec("mjlab") else ["safe_joint_env/mjlab"]
