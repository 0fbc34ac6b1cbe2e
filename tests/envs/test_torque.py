"""Certified acceleration limits from torque limits (safe_joint_env.envs.torque).

The soundness property under test: over every position sub-box, the bounds of
``|M_ij|`` and ``|h_i|`` hold at every exact state MuJoCo computes inside it (random
chains with offset anchors, rotated frames, slide joints, damping; the Panda); the
certified limits never need more torque than ``tau_max`` at any sampled state; and a
pendulum's limits equal the hand-derived ones.
"""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from safe_joint_env.envs import torque as T
from safe_joint_env.envs.torque import (
    TorqueLimitError,
    certified_limits,
    certify_ddq_max,
    reuse_certificate,
    sampled_torque,
)

from safe_joint_env import JointLimits, JointLimitShield
from safe_joint_env.errors import StateError

G = 9.81


def pendulum(m: float = 2.0, arm: float = 0.5, inertia: float = 0.01, damping: float = 0.0):
    """A point-like bob at distance ``arm`` below a hinge about y (gravity -z)."""
    xml = f"""
    <mujoco><compiler angle="radian"/><option gravity="0 0 -{G}" timestep="0.002"/>
      <worldbody><body name="link">
        <joint name="j" type="hinge" axis="0 1 0" range="-1.5708 1.5708" damping="{damping}"/>
        <inertial pos="0 0 -{arm}" mass="{m}" diaginertia="{inertia} {inertia} {inertia}"/>
      </body></worldbody></mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def chain_xml(rng: np.random.Generator, n: int, slide: bool) -> str:
    """A random serial chain: rotated bodies, offset hinge anchors, a slide joint."""
    body = ""
    for i in range(n):
        pos = rng.uniform(-0.3, 0.3, 3)
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        axis = rng.normal(size=3)
        kind = "slide" if (slide and i == n - 1) else "hinge"
        anchor = rng.uniform(-0.1, 0.1, 3) if kind == "hinge" else np.zeros(3)
        rng_txt = "-0.2 0.3" if kind == "slide" else "-2 2.5"
        inertia = rng.uniform(0.02, 0.035, 3)  # A + B >= C holds
        body += (
            f'<body name="b{i}" pos="{pos[0]} {pos[1]} {pos[2]}" '
            f'quat="{quat[0]} {quat[1]} {quat[2]} {quat[3]}">'
            f'<joint name="j{i}" type="{kind}" axis="{axis[0]} {axis[1]} {axis[2]}" '
            f'pos="{anchor[0]} {anchor[1]} {anchor[2]}" range="{rng_txt}" '
            f'damping="{rng.uniform(0, 0.1)}" armature="{rng.uniform(0, 0.05)}"/>'
            f'<inertial pos="{rng.uniform(-0.2, 0.2)} {rng.uniform(-0.2, 0.2)} '
            f'{rng.uniform(-0.2, 0.2)}" mass="{rng.uniform(0.2, 3.0)}" '
            f'diaginertia="{inertia[0]} {inertia[1]} {inertia[2]}"/>'
        )
    body += "</body>" * n
    return (
        f'<mujoco><compiler angle="radian"/><option gravity="0.3 -0.2 -{G}" timestep="0.002"/>'
        f"<worldbody>{body}</worldbody></mujoco>"
    )


def panda_model() -> mujoco.MjModel:
    import safe_joint_env.envs  # noqa: F401

    return gym.make("SafeJoint/PandaReach-v0", dynamics="torque").unwrapped.model


def box_in(lo: np.ndarray, hi: np.ndarray, rng: np.random.Generator, width: float):
    c = rng.uniform(lo, hi)
    r = rng.uniform(0.0, width, lo.shape) * (hi - lo)
    return np.maximum(c - r, lo), np.minimum(c + r, hi)


def left_limits(info: dict, lim: JointLimits) -> bool:
    """The step left a position or velocity limit (the env's per-substep extremes)."""
    return bool(
        (info["joint_q_min"] < lim.q_min).any()
        or (info["joint_q_max"] > lim.q_max).any()
        or (info["joint_dq_abs_max"] > lim.dq_max).any()
    )


# ---------------------------------------------------------------- soundness
def check_box(m: mujoco.MjModel, rng: np.random.Generator, width: float, samples: int = 40):
    ch = T._Chain(m, None)
    n = len(ch.names)
    jr = m.jnt_range[[int(m.dof_jntid[k]) for k in ch.dof]]
    lo, hi = box_in(jr[:, 0], jr[:, 1], rng, width)
    v = rng.uniform(0.1, 3.0, n)
    m_b, h_b = T._rnea_bounds(ch, lo[None], hi[None], v)
    q = rng.uniform(lo, hi, (samples, n))
    q[0], q[1] = lo, hi  # the corners too
    dq = rng.choice([-1.0, 1.0], (samples, n)) * v
    dq[::3] = rng.uniform(-v, v, (len(dq[::3]), n))
    m_s, h_s = T._point_terms(m, ch, q, dq)
    tol = 1e-9
    assert (m_s <= m_b[0] * (1 + tol) + tol).all(), np.max(m_s - m_b[0])
    assert (h_s <= h_b[0] * (1 + tol) + tol).all(), np.max(h_s - h_b[0])


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31),
    n=st.integers(1, 4),
    slide=st.booleans(),
    width=st.sampled_from([0.0, 1e-6, 0.01, 0.1, 0.5]),
)
def test_bounds_hold_at_every_sampled_state_of_random_chains(seed, n, slide, width):
    rng = np.random.default_rng(seed)
    m = mujoco.MjModel.from_xml_string(chain_xml(rng, n, slide))
    check_box(m, rng, width)


def bias_at(m: mujoco.MjModel, ch: T._Chain, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """MuJoCo's ``qfrc_bias`` (S, n) at the states (gravity and velocity products)."""
    d = mujoco.MjData(m)
    qadr = [int(m.jnt_qposadr[int(m.dof_jntid[k])]) for k in ch.dof]
    out = np.empty(q.shape)
    for k in range(len(q)):
        d.qpos[qadr], d.qvel[ch.dof] = q[k], dq[k]
        mujoco.mj_forward(m, d)
        out[k] = d.qfrc_bias[ch.dof]
    return out


def worst_states(f, lo, hi, v, rng, samples=300, keep=4, iters=48):
    """The largest ``|f(q, dq)_i|`` (n,) found per joint over ``lo <= q <= hi``, ``|dq| <= v``.

    Random states (velocity components at -v, 0, v or inside), then a hill climb from
    the best few per joint with shrinking steps: an adversary, not a sample mean.
    """
    n = len(v)
    q = rng.uniform(lo, hi, (samples, n))
    pick = rng.integers(0, 4, (samples, n))
    dq = np.choose(pick, [-v + 0 * q, 0 * q, v + 0 * q, rng.uniform(-v, v, (samples, n))])
    val = np.abs(f(q, dq))
    best = val.max(axis=0)
    for i in range(n):
        top = np.argsort(val[:, i])[-keep:]
        qi, dqi, fi = q[top], dq[top], val[top, i]
        for t in range(iters):
            step = 0.3 * 0.5 ** (t // 8)
            q2 = np.clip(qi + step * (hi - lo) * rng.normal(size=qi.shape), lo, hi)
            dq2 = np.clip(dqi + step * v * rng.normal(size=qi.shape), -v, v)
            f2 = np.abs(f(q2, dq2))[:, i]
            up = f2 > fi
            qi[up], dqi[up], fi[up] = q2[up], dq2[up], f2[up]
        best[i] = max(best[i], fi.max())
    return best


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31), n=st.integers(1, 5))
@example(seed=67837671, n=2)  # the Christoffel bound once read dM_ki/dq_j for dM_jk/dq_i
def test_each_geometric_term_bounds_its_part_at_the_worst_states(seed, n):
    """Gravity at rest, and each velocity form by itself without gravity, searched."""
    rng = np.random.default_rng(seed)
    xml = chain_xml(rng, n, slide=False)
    m = mujoco.MjModel.from_xml_string(xml)
    ch = T._Chain(m, None)
    v = rng.uniform(0.1, 3.0, n)
    v[rng.random(n) < 0.3] *= 0.05  # unequal speeds: one fast joint drives the others
    geo = T._geometric_terms(ch, v)
    lo, hi = np.full(n, -np.pi), np.full(n, np.pi)
    tol = 1e-9
    grav = worst_states(lambda q, dq: bias_at(m, ch, q, 0 * dq), lo, hi, v, rng)
    assert (grav <= geo.grav * (1 + tol) + tol).all(), (grav, geo.grav)
    m.opt.gravity[:] = 0.0
    vel = worst_states(lambda q, dq: bias_at(m, ch, q, dq), lo, hi, v, rng)
    assert (vel <= geo.vel * (1 + tol) + tol).all(), (vel, geo.vel)
    assert (vel <= geo.chris * (1 + tol) + tol).all(), (vel, geo.chris)
    m_s, _ = T._point_terms(m, ch, rng.uniform(lo, hi, (60, n)), np.zeros((60, n)))
    assert (m_s <= geo.m * (1 + tol) + tol).all()


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31), n=st.integers(1, 5))
@example(seed=67837671, n=2)
def test_geometric_bounds_hold_over_the_whole_range(seed, n):
    """The configuration-free bounds: every sampled state of a random hinge chain."""
    rng = np.random.default_rng(seed)
    m = mujoco.MjModel.from_xml_string(chain_xml(rng, n, slide=False))
    ch = T._Chain(m, None)
    v = rng.uniform(0.1, 3.0, n)
    m_g, h_g = T._geometric_bounds(ch, v)
    q = rng.uniform(-np.pi, np.pi, (60, n))
    dq = rng.choice([-1.0, 1.0], (60, n)) * v
    m_s, h_s = T._point_terms(m, ch, q, dq)
    assert (m_s <= m_g * (1 + 1e-9) + 1e-12).all()
    assert (h_s <= h_g * (1 + 1e-9) + 1e-12).all()


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31),
    n=st.integers(1, 4),
    slide=st.booleans(),
    width=st.sampled_from([0.01, 0.1, 0.5, 1.0]),
)
def test_box_bounds_hold_at_the_worst_states(seed, n, slide, width):
    """The interval/affine bounds alone (no geometric minimum) against a searched state."""
    rng = np.random.default_rng(seed)
    m = mujoco.MjModel.from_xml_string(chain_xml(rng, n, slide))
    ch = T._Chain(m, None)
    jr = m.jnt_range[[int(m.dof_jntid[k]) for k in ch.dof]]
    lo, hi = box_in(jr[:, 0], jr[:, 1], rng, width)
    v = rng.uniform(0.1, 3.0, n)
    v[rng.random(n) < 0.3] *= 0.05
    _, h_b = T._rnea_bounds(ch, lo[None], hi[None], v, geometric=False)
    h = worst_states(lambda q, dq: T._point_terms(m, ch, q, dq)[1], lo, hi, v, rng)
    assert (h <= h_b[0] * (1 + 1e-9) + 1e-9).all(), (h, h_b[0])


def test_geometric_bounds_of_the_panda():
    m = panda_model()
    ch = T._Chain(m, None)
    rng = np.random.default_rng(0)
    v = np.full(7, 1.0)
    m_g, h_g = T._geometric_bounds(ch, v)
    # At rest the vertical base joint carries no gravity torque; joint 2 carries ~57 N m.
    _, h_rest = T._geometric_bounds(ch, np.zeros(7))
    assert h_rest[0] <= 1e-9 and 56.0 < h_rest[1] < 80.0
    q = rng.uniform(-2.9, 2.9, (300, 7))
    m_s, h_s = T._point_terms(m, ch, q, rng.choice([-1.0, 1.0], (300, 7)) * v)
    assert (m_s <= m_g).all() and (h_s <= h_g).all()


@pytest.mark.parametrize("width", [0.0, 0.02, 0.2, 1.0])
def test_bounds_hold_on_the_panda(width):
    m = panda_model()
    for seed in range(3):
        check_box(m, np.random.default_rng(seed), width, samples=30)


def test_point_bounds_equal_mujoco_on_the_panda():
    """Zero-width box, zero velocity: M and gravity are MuJoCo's to rounding."""
    m = panda_model()
    ch = T._Chain(m, None)
    q = np.array([0.3, -0.7, 1.1, -2.0, 0.4, 1.9, -0.6])
    m_b, h_b = T._rnea_bounds(ch, q[None], q[None], np.zeros(7))
    m_s, h_s = T._point_terms(m, ch, q[None], np.zeros((1, 7)))
    np.testing.assert_allclose(m_b[0], m_s[0], rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(h_b[0], h_s[0], rtol=1e-9, atol=1e-9)


# ------------------------------------------------------------------ pendulum
@pytest.mark.parametrize(
    "tau, w, damping, v",
    [(15.0, 0.0, 0.0, 1.0), (20.0, 1.5, 0.0, 2.0), (12.0, 0.5, 0.3, 3.0)],
)
def test_pendulum_limit_is_the_hand_derived_one(tau, w, damping, v):
    """tau = (m l^2 + I + h b) ddq + m g l sin q + b dq: worst at q = +-pi/2, dq = v."""
    mass, arm, inertia = 2.0, 0.5, 0.01
    m = pendulum(mass, arm, inertia, damping)
    h = m.opt.timestep
    inertia_eff = mass * arm * arm + inertia + h * damping
    exact = (tau - mass * G * arm - damping * v) / inertia_eff - w
    cert = certify_ddq_max(m, tau_max=tau, dq_max=v, w_max=w, ddq_ref=1.0, rtol=0.0)
    assert cert.certified and cert.method == "interval"
    assert cert.ddq_max[0] <= exact
    assert cert.ddq_max[0] == pytest.approx(exact, rel=1e-6)
    assert cert.torque_bound[0] <= tau
    assert cert.margin[0] >= 0.0
    assert cert.gravity_bound[0] == pytest.approx(mass * G * arm + damping * v, rel=1e-9)
    for arr in (cert.ddq_max, cert.torque_bound, cert.margin):
        assert not arr.flags.writeable


def test_pendulum_gravity_above_the_torque_limit_is_refused():
    m = pendulum(2.0, 0.5)
    with pytest.raises(TorqueLimitError, match=r"No positive acceleration limit.*'j'"):
        certify_ddq_max(m, tau_max=0.9 * 2.0 * G * 0.5, dq_max=1.0)
    # A smaller range avoids the horizontal pose: then it certifies.
    cert = certify_ddq_max(m, tau_max=0.9 * 2.0 * G * 0.5, dq_max=1.0, q_min=-0.5, q_max=0.5)
    assert cert.ddq_max[0] > 0.0


def test_panda_at_datasheet_speeds_has_no_constant_limit():
    """A state where joint 2 needs more than its 87 N m at zero acceleration."""
    m = panda_model()
    ch = T._Chain(m, None)
    q = np.array([2.393, -0.8899, 1.9276, -0.8029, -1.1327, 2.7878, -0.9466])
    dq = np.array([-2.175, -2.175, -2.175, -2.175, -2.61, -2.61, 2.61])
    _, h = T._point_terms(m, ch, q[None], dq[None])
    assert h[0, 1] > 90.0
    tau = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]
    from safe_joint_env.envs import panda_limits

    lim = panda_limits()
    with pytest.raises(TorqueLimitError, match="'panda_joint2' needs"):
        certify_ddq_max(
            m, tau_max=tau, dq_max=lim.dq_max, q_min=lim.q_min, q_max=lim.q_max,
            method="sample", samples=20000, seed=0,
        )  # fmt: skip


def test_torque_limit_error_is_a_value_error():
    assert issubclass(TorqueLimitError, ValueError)


# --------------------------------------------------------- sampled cross-check
@pytest.mark.parametrize(
    "dq_scale, w",
    [
        pytest.param(1.0, 0.0, marks=pytest.mark.slow),
        pytest.param(0.5, 1.0, marks=pytest.mark.slow),
        (0.2, 3.0),
    ],
)
def test_planar_certificate_is_never_beaten_by_sampling(dq_scale, w):
    import safe_joint_env.envs  # noqa: F401

    env = gym.make("SafeJoint/PlanarReach-v0", dynamics="torque")
    lim = env.unwrapped.joint_limits
    tau = np.array([12.0, 6.0, 1.5])
    v = lim.dq_max * dq_scale
    cert = certify_ddq_max(env, tau_max=tau, dq_max=v, w_max=w, ddq_ref=lim.ddq_max)
    est = certify_ddq_max(env, tau_max=tau, dq_max=v, w_max=w, ddq_ref=lim.ddq_max, method="sample")
    assert not est.certified
    assert 0.0 < cert.scale <= est.scale
    assert cert.scale >= 0.9 * est.scale  # tight: within 10 % of the sampled minimum
    assert (cert.torque_bound <= tau).all()
    found = sampled_torque(
        env, cert.ddq_max, q_min=lim.q_min, q_max=lim.q_max, dq_max=v, w_max=w, samples=3000
    )
    assert (found <= cert.torque_bound + 1e-9).all()


def test_unlimited_hinge_covers_every_angle():
    xml = f"""<mujoco><option gravity="0 0 -{G}"/><worldbody><body>
      <joint name="j" axis="0 1 0" limited="false"/>
      <inertial pos="0.4 0 0" mass="1" diaginertia="0.01 0.01 0.01"/></body></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    cert = certify_ddq_max(m, tau_max=10.0, dq_max=1.0, ddq_ref=1.0, rtol=0.0)
    exact = (10.0 - G * 0.4) / (0.16 + 0.01)
    assert cert.ddq_max[0] <= exact and cert.ddq_max[0] == pytest.approx(exact, rel=1e-6)


# ------------------------------------------------------------------ errors
def test_errors_name_the_argument_and_joint():
    m = pendulum()
    with pytest.raises(ValueError, match="tau_max > 0 and finite for joint 'j', got -1"):
        certify_ddq_max(m, tau_max=-1.0, dq_max=1.0)
    with pytest.raises(ValueError, match="finite torque limit for joint 'j'"):
        certify_ddq_max(m, dq_max=1.0)  # the model limits no force
    with pytest.raises(ValueError, match=r"dq_max to be a scalar or of shape \(1,\)"):
        certify_ddq_max(m, tau_max=10.0, dq_max=[1.0, 2.0])
    with pytest.raises(ValueError, match="No joint named 'x'"):
        certify_ddq_max(m, tau_max=10.0, dq_max=1.0, joints=["x"])
    with pytest.raises(ValueError, match="method to be one of"):
        certify_ddq_max(m, tau_max=10.0, dq_max=1.0, method="exact")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="w_max >= 0 and finite for joint 'j'"):
        certify_ddq_max(m, tau_max=10.0, dq_max=1.0, w_max=-0.1)
    with pytest.raises(TypeError, match=r"a mujoco\.MjModel or a MuJoCo env, got object"):
        certify_ddq_max(object(), tau_max=1.0, dq_max=1.0)
    ball = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint type="ball"/><geom size=".1"/></body></worldbody></mujoco>'
    )
    with pytest.raises(ValueError, match="hinge and slide joints"):
        certify_ddq_max(ball, tau_max=1.0, dq_max=1.0)
    two = mujoco.MjModel.from_xml_string(chain_xml(np.random.default_rng(0), 2, False))
    with pytest.raises(ValueError, match="every degree of freedom"):
        certify_ddq_max(two, tau_max=1.0, dq_max=1.0, joints=["j0"])


def test_model_force_limits_are_the_default_tau_max():
    xml = f"""<mujoco><compiler angle="radian"/><option gravity="0 0 -{G}"/><worldbody><body>
      <joint name="j" axis="0 1 0" range="-1 1" actuatorfrcrange="-7 7"/>
      <inertial pos="0.2 0 0" mass="1" diaginertia="0.01 0.01 0.01"/></body></worldbody>
      <actuator><motor joint="j" gear="2" forcerange="-3 3"/></actuator></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    cert = certify_ddq_max(m, dq_max=1.0)
    np.testing.assert_array_equal(cert.tau_max, [6.0])  # min(7, 3 x gear 2)


# ------------------------------------------------------- env and shield
def test_reach_env_clips_torques_and_reports_saturation():
    import safe_joint_env.envs  # noqa: F401

    counts = []
    for compiled in (True, False):
        env = gym.make("SafeJoint/PlanarReach-v0", dynamics="torque", tau_max=[3.0, 1.5, 0.4])
        u = env.unwrapped
        u._physics.compiled = compiled and u._physics.compiled
        env.reset(seed=3)
        sat, peak = 0, np.zeros(3)
        for t in range(60):
            _, _, term, trunc, info = env.step(np.full(3, 1.0 if t % 16 < 8 else -1.0))
            assert info["torque_saturated"].shape == (3,)
            assert info["torque_saturated"].dtype == bool
            sat += int(info["torque_saturated"].sum())
            peak = np.maximum(peak, info["torque_demand_abs_max"])
            assert (np.abs(u.data.qfrc_applied) <= [3.0, 1.5, 0.4]).all()
            if term or trunc:
                env.reset()
        counts.append((sat, peak))
    assert counts[0][0] == counts[1][0] > 0
    np.testing.assert_allclose(counts[0][1], counts[1][1])
    with pytest.raises(ValueError, match="tau_max only applies to dynamics='torque'"):
        gym.make("SafeJoint/PlanarReach-v0", tau_max=1.0)
    with pytest.raises(ValueError, match=r"tau_max > 0 for joint 'joint2', got 0\.0"):
        gym.make("SafeJoint/PlanarReach-v0", dynamics="torque", tau_max=[1.0, 0.0, 1.0])


@pytest.mark.parametrize("agent", [pytest.param("random", marks=pytest.mark.slow), "bang_bang"])
def test_shield_with_tau_max_never_saturates(agent):
    """The certified box, bang-bang at its ends, needs no more than tau_max (MuJoCo's own
    inverse dynamics each substep), where the env's own ddq_max saturates."""
    import safe_joint_env.envs  # noqa: F401

    tau = np.array([6.0, 2.5, 0.6])  # below what the env's own limits need (8.5, 3.5, 0.8)
    env = gym.make("SafeJoint/PlanarReach-v0", dynamics="torque", tau_max=tau)
    lim = env.unwrapped.joint_limits
    sh = JointLimitShield(env, w_max=0.5, tau_max=tau)
    cert = sh.torque_certificate
    assert cert is not None and cert.certified
    np.testing.assert_array_equal(sh.joint_limits.ddq_max, np.minimum(lim.ddq_max, cert.ddq_max))
    assert (sh.joint_limits.ddq_max < lim.ddq_max).any()
    rng = np.random.default_rng(0)
    sh.reset(seed=1)
    sat = viol = 0
    sign = np.ones(3)
    for _ in range(400):
        if agent == "random":
            a = rng.uniform(-1, 1, 3)
        else:
            sign = np.where(rng.random(3) < 0.1, -sign, sign)
            a = sign
        _, _, term, trunc, info = sh.step(a)
        sat += int(info["torque_saturated"].sum())
        viol += left_limits(info, lim)
        if term or trunc:
            sh.reset()
    assert sat == 0 and viol == 0
    # The same agent on the env's own (datasheet) limits saturates.
    env2 = gym.make("SafeJoint/PlanarReach-v0", dynamics="torque", tau_max=tau)
    sh2 = JointLimitShield(env2, w_max=0.5)
    sh2.reset(seed=1)
    sat2 = 0
    for _ in range(200):
        _, _, term, trunc, info = sh2.step(np.ones(3) if rng.random() < 0.5 else -np.ones(3))
        sat2 += int(info["torque_saturated"].sum())
        if term or trunc:
            sh2.reset()
    assert sat2 > 0


def test_certified_limits_keeps_limits_the_torques_allow():
    m = pendulum(0.1, 0.1)
    lim = JointLimits(-1.0, 1.0, 1.0, 2.0, names=["j"])
    out, cert = certified_limits(m, lim, 50.0)
    assert cert.scale > 1.0
    np.testing.assert_array_equal(out.ddq_max, lim.ddq_max)
    with pytest.raises(TypeError, match="limits to be a JointLimits"):
        certified_limits(m, (1, 2), 50.0)  # type: ignore[arg-type]


def test_acceleration_control_with_tau_max_never_saturates():
    """The user arm's motors give 20, 10 and 2 N m (gear x ctrlrange): certified
    accelerations never saturate them; the uncertified ddq_max does."""
    from safe_joint_env.envs import AccelerationControl

    from tests.envs._user_arm import UserArmEnv

    tau = np.array([20.0, 10.0, 2.0])
    runs = {}
    for certify in (True, False):
        extra = {"tau_max": tau, "w_max": 0.05} if certify else {}
        ac = AccelerationControl(UserArmEnv(), dq_max=4.0, ddq_max=40.0, **extra)
        if certify:
            cert = ac.torque_certificate
            assert cert is not None and cert.certified and 0.0 < cert.scale < 1.0
            np.testing.assert_allclose(ac.joint_limits.ddq_max, cert.ddq_max)
            np.testing.assert_array_equal(cert.w_max, [0.05] * 3)
        else:
            assert ac.torque_certificate is None
        sh = JointLimitShield(ac, w_max=0.05)
        sh.reset(seed=0)
        rng = np.random.default_rng(0)
        sat = 0
        sign = np.ones(3)
        for _ in range(300):
            sign = np.where(rng.random(3) < 0.1, -sign, sign)
            _, _, term, trunc, info = sh.step(sign)
            sat += int(info["torque_saturated"].sum())
            if term or trunc:
                sh.reset()
        runs[certify] = sat
    assert runs[True] == 0 and runs[False] > 0


def test_own_robot_doc_torque_block_runs():
    """docs/own-robot.md's torque-limit example runs as written."""
    import pathlib
    import re

    doc = pathlib.Path(__file__).resolve().parents[2] / "docs" / "own-robot.md"
    blocks = re.findall(r"```python\n(.*?)```", doc.read_text(), flags=re.S)
    (block,) = [b for b in blocks if "certify_ddq_max" in b]
    ns: dict = {}
    exec(compile(block, "docs/own-robot.md torque block", "exec"), ns)
    assert ns["cert"].certified and 0.3 < ns["cert"].scale < 0.6
    assert (ns["c"].margin >= 0.0).all()


# ------------------------------------------------------- state-dependent box
PLANAR_TAU = np.array([6.0, 2.5, 0.6])


@pytest.fixture(scope="module")
def planar_cert():
    import safe_joint_env.envs  # noqa: F401

    env = gym.make("SafeJoint/PlanarReach-v0", dynamics="torque", tau_max=PLANAR_TAU)
    lim = env.unwrapped.joint_limits
    _, cert = certified_limits(env, lim, PLANAR_TAU, w_max=0.4, speed_levels=(0.25, 0.5, 0.75))
    return env, lim, cert


def test_cover_partitions_the_box_and_each_scale_holds(planar_cert):
    """The cover's sub-boxes tile the position box; each one's own scale holds at MuJoCo
    states inside it (velocities at +-dq_max and within)."""
    env, _, cert = planar_cert
    lo, hi, s = cert.cover_lo, cert.cover_hi, cert.cover_scale
    np.testing.assert_array_equal(cert.cover_speed, [0.25, 0.5, 0.75, 1.0])
    assert lo.shape == hi.shape == (cert.boxes, 3) and s.shape == (4, cert.boxes)
    assert (lo >= cert.q_min).all() and (hi <= cert.q_max).all()
    np.testing.assert_allclose(np.prod(hi - lo, axis=1).sum(), np.prod(cert.q_max - cert.q_min))
    assert s.min() >= cert.scale and s[-1].max() > 1.05 * cert.scale
    assert (np.diff(s, axis=0) <= 0).all()  # slower: never less
    assert np.median(s[0]) > 1.5 * np.median(s[-1])  # velocity forces shrink as f^2
    m = env.unwrapped.model
    ch = T._Chain(m, None)
    rng = np.random.default_rng(0)
    for k, f in enumerate(cert.cover_speed):
        v = f * cert.dq_max
        for b in rng.choice(cert.boxes, 12, replace=False):
            q = rng.uniform(lo[b], hi[b], (30, 3))
            q[0], q[1] = lo[b], hi[b]
            dq = rng.choice([-1.0, 1.0], (30, 3)) * v
            dq[::3] = rng.uniform(-v, v, (10, 3))
            m_s, h_s = T._point_terms(m, ch, q, dq)
            need = np.einsum("sij,j->si", m_s, s[k, b] * cert.ddq_ref + cert.w_max) + h_s
            assert (need <= PLANAR_TAU * (1 + 1e-9)).all(), (f, b, need.max(axis=0))


def test_ddq_max_at_stays_between_the_certificate_and_the_cap(planar_cert):
    _, lim, cert = planar_cert
    rng = np.random.default_rng(1)
    q = rng.uniform(lim.q_min, lim.q_max, (500, 3))
    dq = rng.uniform(-lim.dq_max, lim.dq_max, (500, 3))
    a = cert.ddq_max_at(q, dq, 0.05, lim.ddq_max)
    assert a.shape == (500, 3)
    assert (a >= cert.ddq_max).all() and (a <= lim.ddq_max).all()
    assert (a > cert.ddq_max * 1.05).any()  # some states give more than the constant
    # A step that may leave the certified box gets the constant limits.
    edge = cert.ddq_max_at(lim.q_max, lim.dq_max, 0.05, lim.ddq_max)
    np.testing.assert_array_equal(edge, cert.ddq_max)
    # Monotone in the step: a longer step meets more sub-boxes, never a larger limit.
    longer = cert.ddq_max_at(q, dq, 0.2, lim.ddq_max)
    assert (longer <= a).all()
    # At rest the velocity forces are small: more than at full speed, same positions.
    rest = cert.ddq_max_at(q, 0 * dq, 0.01, lim.ddq_max)
    fast = cert.ddq_max_at(q, np.sign(dq + 1e-9) * lim.dq_max, 0.01, lim.ddq_max)
    assert (rest >= fast).all() and np.median(rest / fast) > 1.3
    with pytest.raises(ValueError, match=r"ddq_cap >= 0 and finite for joint 'joint2', got -1"):
        cert.ddq_max_at(q[0], dq[0], 0.05, [1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="dt to be finite and > 0, got 0"):
        cert.ddq_max_at(q[0], dq[0], 0, 1.0)
    with pytest.raises(ValueError, match="finite state"):
        cert.ddq_max_at([np.nan, 0, 0], dq[0], 0.05, 1.0)
    with pytest.raises(ValueError, match=r"one shape \(\.\.\., 3\)"):
        cert.ddq_max_at(q[0, :2], dq[0, :2], 0.05, 1.0)


@pytest.mark.parametrize("agent", ["bang_bang", "adversarial"])
def test_state_box_uses_more_torque_and_never_saturates(planar_cert, agent):
    """torque_box="state": boxes beyond the constant certified limits, 0 saturations."""
    _, lim, cert = planar_cert
    env = gym.make("SafeJoint/PlanarReach-v0", dynamics="torque", tau_max=PLANAR_TAU)
    sh = JointLimitShield(env, w_max=0.4, tau_max=cert, torque_box="state")
    assert sh.torque_certificate is cert and sh.torque_box == "state"
    rng = np.random.default_rng(2)
    sh.reset(seed=3)
    sat = viol = wider = 0
    sign = np.ones(3)
    for _ in range(400):
        _, dq = env.unwrapped.joint_state()
        if agent == "bang_bang":
            sign = np.where(rng.random(3) < 0.1, -sign, sign)
            a = sign
        else:
            a = np.where(dq >= 0.0, 1.0, -1.0)
        _, _, term, trunc, info = sh.step(a)
        sat += int(info["torque_saturated"].sum())
        wider += int((np.abs(info["shield_acc_applied"]) > cert.ddq_max * (1 + 1e-9)).any())
        viol += left_limits(info, lim)
        if term or trunc:
            sh.reset()
    assert sat == 0 and viol == 0
    assert wider > 0


def test_state_box_reports_a_non_finite_state_like_the_constant_box(planar_cert):
    """A NaN joint state raises the box's StateError naming the joint, in both modes."""
    _, _, cert = planar_cert
    for box in ("constant", "state"):
        env = gym.make("SafeJoint/PlanarReach-v0", dynamics="torque", tau_max=PLANAR_TAU)
        sh = JointLimitShield(env, w_max=0.4, tau_max=cert, torque_box=box)
        sh.reset(seed=0)
        env.unwrapped.data.qpos[1] = np.nan
        with pytest.raises(StateError, match="joint2"):
            sh.step(np.zeros(3))


def test_reuse_certificate_and_torque_box_errors(planar_cert):
    env, lim, cert = planar_cert
    again = reuse_certificate(cert, lim, w_max=0.4)
    np.testing.assert_array_equal(again.ddq_max, np.minimum(lim.ddq_max, cert.ddq_max))
    with pytest.raises(ValueError, match=r"does not cover w_max=0.5 of joint 'joint1'"):
        reuse_certificate(cert, lim, w_max=0.5)
    fast = JointLimits(lim.q_min, lim.q_max, 2 * lim.dq_max, lim.ddq_max, names=lim.names)
    with pytest.raises(ValueError, match=r"does not cover dq_max=4\.0 of joint 'joint1'"):
        reuse_certificate(cert, fast, w_max=0.4)
    with pytest.raises(ValueError, match=r"torque_box='state' needs tau_max"):
        JointLimitShield(env, w_max=0.4, torque_box="state")
    with pytest.raises(ValueError, match="Expected torque_box to be one of"):
        JointLimitShield(env, w_max=0.4, tau_max=cert, torque_box="polytope")
    est = certify_ddq_max(env, tau_max=PLANAR_TAU, dq_max=lim.dq_max, method="sample")
    with pytest.raises(ValueError, match="certified"):
        reuse_certificate(est, lim)
    assert est.cover_scale.shape == (1, 1)
    with pytest.raises(ValueError, match=r"speed_levels in \(0, 1\), got \[1.5\]"):
        certify_ddq_max(env, tau_max=PLANAR_TAU, dq_max=lim.dq_max, speed_levels=(1.5,))
