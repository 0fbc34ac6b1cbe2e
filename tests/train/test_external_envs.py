"""Any registered env id: --gym-packages, --env-kwargs, torque envs through AccelerationControl."""

import json
import os
import subprocess
import sys
import textwrap

import pytest
import yaml

TINY = ["--hyperparams", "n_steps=64", "batch_size=32", "n_epochs=1"]

#: A user's module: their own MuJoCo arm (torque actuators) registered under their own id.
USER_MODULE = textwrap.dedent('''
    import os, tempfile
    import numpy as np
    import gymnasium as gym
    from gymnasium import spaces
    from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

    XML = """
    <mujoco model="tmp_arm">
      <compiler angle="radian"/>
      <option timestep="0.002"/>
      <default><joint damping="0.05" armature="0.05" limited="true"/>
        <geom type="capsule" size="0.03" density="1000" contype="0" conaffinity="0"/></default>
      <worldbody>
        <body name="l1" pos="0 0 0.5"><joint name="shoulder" type="hinge" axis="0 1 0" range="-2 2"/>
          <geom fromto="0 0 0 0.3 0 0"/>
          <body name="l2" pos="0.3 0 0"><joint name="elbow" type="hinge" axis="0 1 0" range="-2.2 2.2"/>
            <geom fromto="0 0 0 0.25 0 0"/></body></body>
      </worldbody>
      <actuator><motor joint="shoulder" gear="20" ctrlrange="-1 1"/>
        <motor joint="elbow" gear="10" ctrlrange="-1 1"/></actuator>
    </mujoco>
    """

    class TmpArm(MujocoEnv):
        metadata = {"render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"], "render_fps": 50}

        def __init__(self, frame_skip=10, **kwargs):
            self.metadata = {**self.metadata, "render_fps": round(1 / (0.002 * frame_skip))}
            fd, path = tempfile.mkstemp(suffix=".xml")
            os.write(fd, XML.encode()); os.close(fd)
            try:
                MujocoEnv.__init__(self, path, frame_skip, spaces.Box(-np.inf, np.inf, (4,), np.float64), **kwargs)
            finally:
                os.unlink(path)

        def step(self, action):
            self.do_simulation(action, self.frame_skip)
            obs = self._get_obs()
            return obs, -float(np.sum(np.square(obs[:2] - 0.5))), False, False, {}

        def _get_obs(self):
            return np.concatenate([self.data.qpos, self.data.qvel])

        def reset_model(self):
            self.set_state(self.init_qpos + self.np_random.uniform(-0.3, 0.3, 2), np.zeros(2))
            return self._get_obs()

    gym.register(id="TmpMod/Arm-v0", entry_point=TmpArm, max_episode_steps=40)
''')

ADAPTERS = {"TmpMod/Arm-v0": {"dq_max": 3.0, "ddq_max": [20.0, 20.0], "w_max": "calibrate",
                              "calibration": {"steps": 200, "seed": 0, "margin": 1.5}}}  # fmt: skip


@pytest.fixture
def user_dir(tmp_path):
    (tmp_path / "tmpmod.py").write_text(USER_MODULE)
    (tmp_path / "adapters.yml").write_text(yaml.safe_dump(ADAPTERS))
    return tmp_path


def run(cwd, *args, check=True):
    env = {**os.environ, "MUJOCO_GL": "egl"}
    out = subprocess.run([sys.executable, "-m", "safe_joint_env.train", *args], capture_output=True,
                         text=True, env=env, timeout=600, cwd=cwd)  # fmt: skip
    if check and out.returncode != 0:
        raise AssertionError(f"exit {out.returncode}\n{out.stdout}\n{out.stderr}")
    return out


@pytest.mark.slow
def test_a_users_registered_torque_env_trains_with_the_robust_shield(user_dir):
    d = user_dir / "run"
    run(user_dir, "train", "--gym-packages", "tmpmod", "--env", "TmpMod/Arm-v0", "--adapters-file", "adapters.yml",
        "--env-kwargs", "frame_skip=5", "--shield", "robust", "--timesteps", "128", "--n-envs", "1",
        "--eval-episodes", "2", "--out", str(d), "--no-progress", *TINY)  # fmt: skip
    cfg = yaml.safe_load((d / "config.yaml").read_text())
    assert cfg["gym_packages"] == ["tmpmod"] and cfg["env_kwargs"] == {"frame_skip": 5}
    assert cfg["adapter"]["w_max"] == "calibrate" and cfg["adapter"]["ddq_max"] == [20.0, 20.0]
    adapter = json.loads((d / "adapter.json").read_text())
    assert len(adapter["w_max"]) == 2 and all(w > 0 for w in adapter["w_max"])
    assert adapter["calibration_result"]["steps"] == 200
    m = json.loads((d / "metrics.json").read_text())
    assert m["eval"]["steps"] == 80 and m["eval"]["episodes"] == 2  # 40-step episodes
    assert m["adapter"]["w_max"] == adapter["w_max"]
    assert "violations_torque_per_episode" in m["eval"]
    # Evaluation picks the run's module, env kwargs and calibrated budget from the folder.
    res = run(user_dir, "evaluate", "--model", str(d / "model.zip"), "--episodes", "1",
              "--disturbance", "adversarial", check=False)  # fmt: skip
    assert res.returncode == 2 and "add --gym-packages tmpmod" in res.stderr  # not imported
    res = run(user_dir, "evaluate", "--model", str(d / "model.zip"), "--episodes", "1",
              "--disturbance", "adversarial", "--gym-packages", "tmpmod")  # fmt: skip
    assert "NaN" not in res.stdout  # strict JSON: null where there is no number
    ev = json.loads(res.stdout)["eval"]
    assert ev["steps"] == 40 and ev["violation_episode_rate"] == 0.0


def in_process(args, capsys):
    from safe_joint_env.train.cli import main

    try:
        code = main(args)
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (
            ["--gym-packages", "no_such_module_h4"],
            "Cannot import --gym-packages module 'no_such_module_h4'",
        ),
        (
            ["--gym-packages", "tmpmod", "--env-kwargs", "bogus=1"],
            "Cannot make 'TmpMod/Arm-v0' with this setting",
        ),
        (
            ["--gym-packages", "tmpmod", "--dynamics", "torque"],
            "--dynamics torque applies to the SafeJoint envs only",
        ),
        (
            ["--gym-packages", "tmpmod", "--env-kwargs", "dynamics=torque"],
            "--env-kwargs sets ['dynamics']",
        ),
        (
            ["--gym-packages", "tmpmod", "--env-kwargs", "frame_skip"],
            "Expected an --env-kwargs entry key=value",
        ),
        (["--adapters-file", "nowhere.yml"], "Cannot read adapters from nowhere.yml"),
    ],
)
def test_external_env_errors_exit_2(user_dir, capsys, monkeypatch, extra, message):
    monkeypatch.chdir(user_dir)
    monkeypatch.syspath_prepend(str(user_dir))
    args = [
        "train",
        "--env",
        "TmpMod/Arm-v0",
        "--adapters-file",
        "adapters.yml",
        "--timesteps",
        "64",
        *extra,
    ]
    if "--adapters-file" in extra:
        args = ["train", "--env", "TmpMod/Arm-v0", "--gym-packages", "tmpmod", *extra]
    code, err = in_process(args, capsys)
    assert code == 2 and err.startswith("error: ") and err.count("\n") == 1, err
    assert message in err, err


def test_a_torque_env_without_an_adapter_entry_is_refused(user_dir, capsys, monkeypatch):
    monkeypatch.chdir(user_dir)
    monkeypatch.syspath_prepend(str(user_dir))
    (user_dir / "empty.yml").write_text("{}\n")
    code, err = in_process(["train", "--env", "TmpMod/Arm-v0", "--gym-packages", "tmpmod", "--adapters-file",
                            "empty.yml", "--timesteps", "64"], capsys)  # fmt: skip
    assert code == 2 and "AccelerationControl" in err and "adapters file" in err, err


def test_adapter_entries_are_validated(tmp_path):
    from safe_joint_env.train.config import ConfigError, load_adapter

    assert load_adapter("Reacher-v5")["w_max"] == "calibrate"  # the package's file
    assert load_adapter("SafeJoint/PlanarReach-v0") is None
    f = tmp_path / "a.yml"
    for entry, msg in [
        ({"dq_max": 1}, "needs ddq_max"),
        ({"dq_max": 1, "ddq_max": 2, "w_maxx": 1}, r"unknown keys \['w_maxx'\]"),
        (
            {"dq_max": 1, "ddq_max": 2, "w_max": "big"},
            "w_max to be 'calibrate', a number or a list",
        ),
        (
            {"dq_max": 1, "ddq_max": 2, "calibration": {"step": 3}},
            r"calibration has unknown keys \['step'\]",
        ),
    ]:
        f.write_text(yaml.safe_dump({"X-v0": entry}))
        with pytest.raises(ConfigError, match=msg):
            load_adapter("X-v0", f)
    f.write_text(yaml.safe_dump({"X-v0": {"dq_max": 1, "ddq_max": 2, "w_max": [0.1, 0.2]}}))
    spec = load_adapter("X-v0", f)
    assert (
        spec["w_max"] == [0.1, 0.2]
        and spec["calibration"]["steps"] == 4000
        and spec["control"] == "substep"
    )


@pytest.mark.slow
def test_reacher_v5_trains_through_the_packaged_adapter(tmp_path):
    d = tmp_path / "reacher"
    run(tmp_path, "train", "--env", "Reacher-v5", "--shield", "robust", "--timesteps", "256", "--n-envs", "1",
        "--eval-episodes", "1", "--out", str(d), "--no-progress", *TINY)  # fmt: skip
    m = json.loads((d / "metrics.json").read_text())
    assert m["eval"]["steps"] == 50 and len(m["adapter"]["w_max"]) == 2
    assert m["adapter"]["calibration_result"]["admissible"] is True
