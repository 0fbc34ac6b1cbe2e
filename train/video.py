"""Videos of shielded episodes with each joint's position drawn against its limits.

`record_video` renders an episode (``render_mode="rgb_array"``; headless with
``MUJOCO_GL=egl``) and puts a side panel next to every frame: one track per joint from
its lower to its upper position limit, the joint's position at the step's end, the range
it swept within the step (continuous time, from the env's ``info``) and the limits; a
joint past a limit turns red and the violating steps are counted. MP4 is written with
``imageio`` + ``imageio-ffmpeg``, GIF with ``imageio`` (the ``video`` extra:
``pip install "safe-joint-env[video]"``).

``python -m safe_joint_env.train.video --out docs/assets/panda_adversarial.gif`` writes the
README's GIF: PandaReach under the adversarial disturbance, no shield next to the robust
shield, the same agent (full acceleration toward the limits) on both sides.
"""

from __future__ import annotations

import argparse
import os
import pathlib
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
from numpy.typing import NDArray
from safe_joint_env.train.config import ConfigError

if TYPE_CHECKING:
    from safe_joint_env.train.run import EnvSetting

__all__ = ["JointPanel", "check_video_path", "episode_frames", "record_video", "write_video"]

Policy = Callable[[Any, int], Any]
VIDEO_SUFFIXES = (".mp4", ".gif")


def check_video_path(path: str | os.PathLike[str]) -> pathlib.Path:
    """A writable ``.mp4`` or ``.gif`` path with the video extra installed, or `ConfigError`."""
    from safe_joint_env.train.config import check_output_path

    given, path = str(path), pathlib.Path(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise ConfigError(f"Expected a video file ending in .mp4 or .gif, got {given!r}")
    try:
        import imageio  # noqa: F401

        if path.suffix.lower() == ".mp4":
            import imageio_ffmpeg  # noqa: F401
    except ImportError as exc:
        raise ConfigError(
            f"Writing {path.suffix} needs the video extra: pip install 'safe-joint-env[video]' ({exc})"
        ) from exc
    return check_output_path(path, what="--video", folder=False)


class JointPanel:
    """A matplotlib side panel: each joint's position against its limits, as an RGB image.

    Args:
        limits: The joints' [`JointLimits`][safe_joint_env.limits.JointLimits] (infinite limits are drawn
            as +-pi around 0).
        height: Panel height in pixels (the frame's height).
        width: Panel width in pixels.
        title: First line of the panel's title (e.g. the shield).
    """

    def __init__(self, limits: Any, height: int, width: int, title: str = "") -> None:
        import matplotlib

        matplotlib.use("Agg")
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.limits = limits
        n = limits.n
        dpi = 100
        self.fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor="white")
        FigureCanvasAgg(self.fig)
        self.ax = ax = self.fig.add_axes((0.25, 0.1, 0.7, 0.72))
        lo = np.where(np.isfinite(limits.q_min), limits.q_min, -np.pi)
        hi = np.where(np.isfinite(limits.q_max), limits.q_max, np.pi)
        self._lo, self._span = lo, np.maximum(hi - lo, 1e-9)
        y = np.arange(n)[::-1]
        self._y = y
        ax.set_xlim(-0.18, 1.18)
        ax.set_ylim(-0.7, n - 0.3)
        ax.axvspan(-0.18, 0.0, color="#D55E00", alpha=0.12, lw=0)
        ax.axvspan(1.0, 1.18, color="#D55E00", alpha=0.12, lw=0)
        ax.axvline(0.0, color="#D55E00", ls="--", lw=1.2, label="limits")
        ax.axvline(1.0, color="#D55E00", ls="--", lw=1.2)
        ax.hlines(y, 0.0, 1.0, color="#BBBBBB", lw=3, zorder=1)
        names = limits.names or tuple(f"joint {j}" for j in range(n))
        ax.set_yticks(y, [str(nm).replace("panda_", "") for nm in names], fontsize=7)
        ax.set_xticks([0.0, 0.5, 1.0], ["q_min", "", "q_max"], fontsize=7)
        ax.tick_params(length=0)
        for side in ("top", "right", "left"):
            ax.spines[side].set_visible(False)
        self._sweep = ax.hlines(y, 0.0, 0.0, color="#0072B2", lw=6, alpha=0.45, zorder=2,
                                label="range within step")  # fmt: skip
        (self._dot,) = ax.plot(np.zeros(n), y, "o", color="#0072B2", ms=5, zorder=3, label="q")
        (self._bad,) = ax.plot([], [], "o", color="#D55E00", ms=7, zorder=4, label="past a limit")
        self._title = self.fig.text(0.55, 0.985, title, ha="center", va="top", fontsize=8,
                                    fontweight="bold")  # fmt: skip
        self._status = self.fig.text(0.55, 0.91, "", ha="center", va="top", fontsize=7)
        self.head = title

    def draw(
        self,
        q: NDArray[np.float64],
        q_lo: NDArray[np.float64] | None,
        q_hi: NDArray[np.float64] | None,
        status: str,
    ) -> NDArray[np.uint8]:
        """The panel for one step: positions ``q`` (n,), swept range ``[q_lo, q_hi]`` (n,), rad."""
        x = (np.asarray(q, dtype=np.float64) - self._lo) / self._span
        lo = x if q_lo is None else (np.asarray(q_lo) - self._lo) / self._span
        hi = x if q_hi is None else (np.asarray(q_hi) - self._lo) / self._span
        out = (lo < -1e-9) | (hi > 1 + 1e-9)
        colors = np.where(out, "#D55E00", "#0072B2")
        self._dot.set_xdata(np.clip(x, -0.17, 1.17))
        self._dot.set_markerfacecolor("#FFFFFF")
        self._dot.set_markeredgecolor("#000000")
        self._bad.set_data(np.clip(x[out], -0.17, 1.17), self._y[out])
        segs = [
            [(max(a, -0.17), yy), (min(b, 1.17), yy)]
            for a, b, yy in zip(lo, hi, self._y, strict=True)
        ]
        self._sweep.set_segments(segs)
        self._sweep.set_colors(list(colors))
        self._status.set_text(status)
        self.fig.canvas.draw()
        rgba = np.asarray(self.fig.canvas.buffer_rgba())
        return rgba[..., :3].copy()


def _brighten(env: Any) -> None:
    """Lighter robot and headlight for the render only (rgba and visual settings, not physics)."""
    model = getattr(env.unwrapped, "model", None)
    if model is None:
        return
    rgb = model.geom_rgba[:, :3]
    gray = (np.ptp(rgb, axis=1) < 0.05) & (model.geom_matid < 0)  # untextured grey links
    model.geom_rgba[gray, :3] = (0.86, 0.86, 0.90)
    model.vis.headlight.ambient[:] = np.maximum(model.vis.headlight.ambient, 0.4)
    model.vis.headlight.diffuse[:] = np.maximum(model.vis.headlight.diffuse, 0.7)


def episode_frames(
    policy: Policy | Any,
    env: EnvSetting | str = "SafeJoint/PandaReach-v0",
    *,
    seed: int = 0,
    size: int = 320,
    max_steps: int | None = None,
    deterministic: bool = True,
    title: str | None = None,
    **setting: Any,
) -> tuple[list[NDArray[np.uint8]], dict[str, Any]]:
    """Frames (render | joint panel) of one episode and a summary of it.

    Args:
        policy: An SB3 model (``predict``) or a callable ``policy(obs, step) -> action``.
        env: The env (`EnvSetting`: env id, shield, disturbance, ...), or a registered id
            whose `EnvSetting` the ``setting`` keywords give (``shield``,
            ``disturbance`` (default ``"adversarial"`` here), ``alpha``, ``dynamics``,
            ``env_kwargs``, ``gym_packages``, ``adapter``, ``settings``, ``observe_box``
            for a ``shield_box_critic`` model).
        seed: Seed of the episode's reset.
        size: Render height and width, px (the panel is as high and as wide).
        max_steps: Stop after this many steps (default: the episode's end).
        deterministic: For an SB3 model's ``predict``.
        title: Panel title (default: the shield and disturbance).
        **setting: `EnvSetting` fields for an ``env`` given by id.

    Returns:
        ``(frames, summary)``: RGB arrays of shape (size, size + panel width, 3), one per
        step plus the initial state; ``summary`` has ``steps``, ``violation_steps``,
        ``return`` (the task's, without a shield's penalty), ``fps`` (the env's
        ``render_fps``).
    """
    from safe_joint_env.train.run import EnvSetting, make_env_fn

    if isinstance(env, EnvSetting):
        if setting:
            raise TypeError(
                f"episode_frames: {sorted(setting)} with an EnvSetting (give them in it)"
            )
        chosen = env
    else:
        chosen = EnvSetting(env, **{"disturbance": "adversarial", **setting})
    shield, disturbance = chosen.shield, chosen.disturbance
    own = dict(chosen.env_kwargs)
    kwargs = {**own, "render_mode": "rgb_array", "width": size, "height": size}
    try:
        env = make_env_fn(chosen.replace(env_kwargs=kwargs))()
    except TypeError as exc:  # an env without width/height
        if "width" not in str(exc) and "height" not in str(exc):
            raise
        env = make_env_fn(chosen.replace(env_kwargs={**own, "render_mode": "rgb_array"}))()
    act: Callable[[Any, int], Any]
    if hasattr(policy, "predict"):
        act = lambda obs, _t: policy.predict(obs, deterministic=deterministic)[0]  # noqa: E731
    else:
        act = policy
    try:
        _brighten(env)
        limits = env.get_wrapper_attr("joint_limits")
        state = env.get_wrapper_attr("joint_state")
        obs, _ = env.reset(seed=seed)
        first = env.render()
        h = first.shape[0]
        panel = JointPanel(limits, h, h, title or f"{shield} shield, {disturbance} w")
        q, _ = state()
        frames = [np.hstack([first, panel.draw(q, None, None, "step 0: 0 violating")])]
        steps, violating, ret, done = 0, 0, 0.0, False
        while not done and (max_steps is None or steps < max_steps):
            obs, r, term, trunc, info = env.step(act(obs, steps))
            steps += 1
            ret += float(info.get("reward_task", r))
            violating += int(info.get("cost", 0.0) > 0)
            done = term or trunc
            q, _ = state()
            status = f"step {steps}: {violating} violating"
            side = panel.draw(q, info.get("joint_q_min"), info.get("joint_q_max"), status)
            frames.append(np.hstack([env.render(), side]))
        fps = int(env.metadata.get("render_fps") or env.unwrapped.metadata.get("render_fps") or 20)
    finally:
        env.close()
    return frames, {"steps": steps, "violation_steps": violating, "return": ret, "fps": fps}


def write_video(
    path: str | os.PathLike[str], frames: Sequence[NDArray[np.uint8]], fps: float = 20.0
) -> pathlib.Path:
    """Write RGB frames as ``.mp4`` (H.264 through imageio-ffmpeg) or ``.gif`` (looping)."""
    import imageio.v2 as iio

    path = check_video_path(path)
    if path.suffix.lower() == ".gif":
        iio.mimsave(path, list(frames), duration=1000.0 / fps, loop=0)
    else:
        # H.264 needs even sizes: pad by one pixel where needed.
        h, w = frames[0].shape[:2]
        pad = ((0, h % 2), (0, w % 2), (0, 0))
        with iio.get_writer(path, fps=fps, codec="libx264", quality=7,
                            macro_block_size=1) as writer:  # fmt: skip
            for f in frames:
                writer.append_data(np.pad(f, pad, mode="edge"))
    return path


def record_video(
    path: str | os.PathLike[str],
    policy: Policy | Any,
    env: EnvSetting | str = "SafeJoint/PandaReach-v0",
    **kwargs: Any,
) -> dict[str, Any]:
    """Record one episode of ``policy`` with the joint panel to ``path`` (``.mp4`` or ``.gif``).

    ``kwargs`` go to `episode_frames` (shield, disturbance, alpha, dynamics, seed,
    size, max_steps, ...). Returns the episode's summary with ``path`` and ``frames``.
    """
    path = check_video_path(path)
    frames, summary = episode_frames(policy, env, **kwargs)
    write_video(path, frames, fps=summary["fps"])
    return {**summary, "path": str(path), "frames": len(frames)}


def toward_the_limits(n: int, period: int = 60) -> Policy:
    """A reckless agent: full acceleration on every joint, reversing every ``period`` steps."""

    def policy(_obs: Any, step: int) -> NDArray[np.float32]:
        sign = 1.0 if (step // period) % 2 == 0 else -1.0
        return np.full(n, sign, dtype=np.float32)

    return policy


def readme_gif(
    path: str | os.PathLike[str] = "docs/assets/panda_adversarial.gif",
    *,
    size: int = 240,
    steps: int = 100,
    every: int = 2,
    seed: int = 0,
) -> dict[str, Any]:
    """The README's GIF: PandaReach, adversarial disturbance, no shield | robust shield.

    Both sides run the same reckless agent (`toward_the_limits`) from the same reset;
    every ``every``-th frame is kept to keep the file small.
    """
    n = 7
    sides = []
    info = {}
    for shield in ("none", "robust"):
        frames, summary = episode_frames(
            toward_the_limits(n), "SafeJoint/PandaReach-v0", shield=shield, disturbance="adversarial",
            seed=seed, size=size, max_steps=steps,
            title=f"{'no shield' if shield == 'none' else 'robust shield'}, adversarial w",
        )  # fmt: skip
        sides.append(frames)
        info[shield] = summary
    gap = np.full((sides[0][0].shape[0], 6, 3), 255, dtype=np.uint8)
    frames = [np.hstack([a, gap, b]) for a, b in zip(*sides, strict=True)][::every]
    out = write_video(path, frames, fps=info["robust"]["fps"] / every)
    return {"path": str(out), "frames": len(frames), "bytes": out.stat().st_size, **info}


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m safe_joint_env.train.video --out docs/assets/panda_adversarial.gif``."""
    ap = argparse.ArgumentParser(description=readme_gif.__doc__)
    ap.add_argument(
        "--out", default="docs/assets/panda_adversarial.gif", help="a .gif or .mp4 file"
    )
    ap.add_argument("--size", type=int, default=240, help="render size, px")
    ap.add_argument("--steps", type=int, default=100, help="episode steps")
    ap.add_argument("--every", type=int, default=2, help="keep every n-th frame")
    args = ap.parse_args(argv)
    try:
        res = readme_gif(args.out, size=args.size, steps=args.steps, every=args.every)
    except ConfigError as exc:
        ap.exit(2, f"error: {exc}\n")
    print(
        f"{res['path']}: {res['frames']} frames, {res['bytes'] / 1e6:.2f} MB; violating steps: "
        f"no shield {res['none']['violation_steps']} of {res['none']['steps']}, "
        f"robust {res['robust']['violation_steps']} of {res['robust']['steps']}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
