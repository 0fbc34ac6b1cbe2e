"""Forward kinematics of a serial chain of hinge joints, batched in torch.

`TorchChain` holds, for each of the n joints, the fixed transform from the previous
joint's frame to this joint's frame (every body in between composed) and the joint
axis; `TorchChain.from_mujoco` reads them from a compiled ``MjModel`` (no mujoco import
here: the model is passed in). ``position(q)`` maps ``(..., n)`` joint angles to the
``(..., 3)`` world position of the end point, with no Python loop over the batch.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

__all__ = ["TorchChain"]


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


class TorchChain:
    """A serial chain of n hinge joints: end-point position for batched joint angles.

    Frame ``k`` (after joint ``k``) is ``F_k = F_{k-1} [R_k | p_k] Rot(axis_k, q_k)``
    with ``F_{-1}`` the world; the end point is ``F_{n-1} [R_n | p_n]``'s origin.

    Args:
        rot: (n + 1, 3, 3) fixed rotations ``R_k`` (the last one leads to the end point).
        pos: (n + 1, 3) fixed translations ``p_k``, m.
        axis: (n, 3) unit joint axes in their joint frames.
        device: Torch device.
        dtype: Torch dtype of the computation.

    Raises:
        ValueError: shapes that do not agree, or an axis that is not a unit vector.
    """

    def __init__(
        self,
        rot: Any,
        pos: Any,
        axis: Any,
        *,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        rot = np.asarray(rot, dtype=np.float64)
        pos = np.asarray(pos, dtype=np.float64)
        axis = np.asarray(axis, dtype=np.float64)
        n = axis.shape[0] if axis.ndim == 2 else -1
        if axis.shape != (n, 3) or rot.shape != (n + 1, 3, 3) or pos.shape != (n + 1, 3):
            raise ValueError(
                f"Expected axis (n, 3), rot (n + 1, 3, 3), pos (n + 1, 3), got {axis.shape}, "
                f"{rot.shape}, {pos.shape}"
            )
        norms = np.linalg.norm(axis, axis=1)
        if not np.allclose(norms, 1.0, atol=1e-9):
            raise ValueError(f"Expected unit joint axes, got norms {norms}")
        self.n = n
        self.dtype = dtype
        self.device = torch.device("cpu") if device is None else torch.device(device)

        def t(x: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(x.copy(), dtype=dtype, device=self.device)

        self._rot, self._pos, self._axis = t(rot), t(pos), t(axis)
        k = np.zeros((n, 3, 3))
        k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
        k = k - k.transpose(0, 2, 1)
        self._k, self._k2 = t(k), t(k @ k)

    @classmethod
    def from_mujoco(
        cls,
        model: Any,
        joint_names: list[str] | tuple[str, ...],
        site: str,
        *,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> TorchChain:
        """The chain from the world to ``site`` through ``joint_names`` of an ``MjModel``.

        Every body between two joints is composed into one fixed transform; the joints
        must be hinges with their anchor at their body's origin, be the only joints on
        the path, and be listed from the base outward.

        Raises:
            ValueError: an unknown name, a joint that is not a hinge or not on the
                site's path, an anchor off the body origin, or another joint on the path.
        """
        import mujoco

        def ident(kind: Any, what: str, name: str) -> int:
            i = mujoco.mj_name2id(model, kind, name)
            if i < 0:
                raise ValueError(f"No {what} named {name!r} in the model")
            return int(i)

        sid = ident(mujoco.mjtObj.mjOBJ_SITE, "site", site)
        jids = [ident(mujoco.mjtObj.mjOBJ_JOINT, "joint", j) for j in joint_names]
        path = []
        b = int(model.site_bodyid[sid])
        while b != 0:
            path.append(b)
            b = int(model.body_parentid[b])
        path.reverse()
        joint_of = {
            int(model.jnt_bodyid[j]): (name, j) for name, j in zip(joint_names, jids, strict=True)
        }
        rots, poss, axes = [], [], []
        r_acc, p_acc = np.eye(3), np.zeros(3)
        order = []
        for body in path:
            r_b = _quat_to_mat(model.body_quat[body])
            p_acc = p_acc + r_acc @ model.body_pos[body]
            r_acc = r_acc @ r_b
            nj = int(model.body_jntnum[body])
            if body in joint_of:
                name, j = joint_of[body]
                if nj != 1:
                    raise ValueError(f"Expected joint {name!r} alone on its body, got {nj} joints")
                if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                    raise ValueError(f"Expected joint {name!r} to be a hinge")
                if np.any(model.jnt_pos[j] != 0.0):
                    raise ValueError(f"Expected joint {name!r} anchored at its body origin")
                rots.append(r_acc)
                poss.append(p_acc)
                axes.append(model.jnt_axis[j] / np.linalg.norm(model.jnt_axis[j]))
                order.append(name)
                r_acc, p_acc = np.eye(3), np.zeros(3)
            elif nj:
                raise ValueError(f"Body {body} on the path to {site!r} has joints not listed")
        if order != list(joint_names):
            raise ValueError(
                f"Expected joints {list(joint_names)} on the path to {site!r}, base outward; "
                f"found {order}"
            )
        rs = _quat_to_mat(model.site_quat[sid])
        rots.append(r_acc @ rs)
        poss.append(p_acc + r_acc @ model.site_pos[sid])
        return cls(np.stack(rots), np.stack(poss), np.stack(axes), device=device, dtype=dtype)

    def position(self, q: torch.Tensor) -> torch.Tensor:
        """World position of the end point, m, (..., 3), for joint angles (..., n), rad."""
        if q.shape[-1] != self.n:
            raise ValueError(f"Expected q of shape (..., {self.n}), got {tuple(q.shape)}")
        q = q.to(self.dtype)
        s, c = torch.sin(q)[..., None, None], torch.cos(q)[..., None, None]
        eye = torch.eye(3, dtype=self.dtype, device=self.device)
        rj = eye + s * self._k + (1.0 - c) * self._k2  # (..., n, 3, 3), Rodrigues
        # Joint rotation then the next fixed transform, for every joint at once.
        a = rj @ self._rot[1:]  # (..., n, 3, 3)
        b = (rj @ self._pos[1:, :, None])[..., 0]  # (..., n, 3)
        rot = self._rot[0].expand(*q.shape[:-1], 3, 3)
        pos = self._pos[0].expand(*q.shape[:-1], 3)
        for k in range(self.n):  # along the chain (n is 7), batched over the envs
            pos = pos + (rot @ b[..., k, :, None])[..., 0]
            rot = rot @ a[..., k, :, :]
        return pos
