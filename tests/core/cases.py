"""Limit sets used across the core tests (paper and datasheet values: see README)."""

import numpy as np

from safe_joint_env import JointLimits

BAXTER = JointLimits(
    q_min=[-1.7016, -2.147, -3.0541, -0.05, -3.059, -1.5707, -3.059],
    q_max=[1.7016, 1.047, 3.0541, 2.618, 3.059, 2.094, 3.059],
    dq_max=[2, 2, 2, 2, 4, 4, 4],
    ddq_max=[12, 2, 30, 30, 30, 30, 30],
)
PANDA = JointLimits(
    q_min=[-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973],
    q_max=[2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973],
    dq_max=[2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61],
    ddq_max=[15, 7.5, 10, 12.5, 15, 20, 20],
    names=[f"panda_joint{i}" for i in range(1, 8)],
)
SINGLE = JointLimits(q_min=-2.0, q_max=2.0, dq_max=5.0, ddq_max=10.0)
FIG2 = JointLimits(q_min=-0.5, q_max=0.5, dq_max=2.0, ddq_max=10.0)
CONTINUOUS = JointLimits(
    q_min=[-np.inf, -1.0, -np.inf], q_max=[np.inf, np.inf, 0.5], dq_max=3.0, ddq_max=10.0
)

#: (id, limits, dt) for parametrized tests.
LIMIT_CASES = [
    ("single-dt0.1", SINGLE, 0.1),
    ("single-dt0.01", SINGLE, 0.01),
    ("fig2-dt0.1", FIG2, 0.1),
    ("baxter-dt0.05", BAXTER, 0.05),
    ("panda-dt0.1", PANDA, 0.1),
    ("panda-dt0.002", PANDA, 0.002),
    ("continuous-dt0.05", CONTINUOUS, 0.05),
]
