"""The shield at GPU scale: the acceleration box for batched torch states.

``import safe_joint_env`` never imports torch; this subpackage does. See docs/torch.md.

- `AccelerationBounds`: the box (Alg. 3-4 or Eq. 2) on any device; float32 sound by
  construction (float64 evaluation rounded inward) or float64 equal to the numpy path.
- `TorchDoubleIntegratorEnv`: a reference batched double-integrator reach env.
- `TorchJointLimitShield`: a vector-env wrapper that shields batched torch envs.
"""

from safe_joint_env.torch._bounds import AccelerationBounds, Box, BoxDetail
from safe_joint_env.torch.envs import TorchDoubleIntegratorEnv, continuous_excess
from safe_joint_env.torch.vector import TorchJointLimitShield

__all__ = [
    "AccelerationBounds",
    "Box",
    "BoxDetail",
    "TorchDoubleIntegratorEnv",
    "TorchJointLimitShield",
    "continuous_excess",
]
