"""`ReachTask`'s rules as a property: success, arrival, the streak and the end."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from safe_joint_env.envs._task import ReachTask

finite = st.floats(0.0, 10.0, allow_subnormal=True)
#: speeds and distances exactly at the thresholds too (the tests are < and <=)
steps = st.lists(
    st.tuples(finite | st.just("threshold"), finite | st.just("stop")), min_size=1, max_size=40
)


@settings(max_examples=300, deadline=None)
@given(
    steps=steps,
    threshold=st.floats(1e-6, 5.0),
    stop_speed=st.none() | st.floats(1e-6, 5.0),
    k=st.integers(1, 4),
    terminate=st.booleans(),
    reward_type=st.sampled_from(["dense", "sparse"]),
    bonus=st.floats(-10.0, 10.0),
)
def test_success_is_the_distance_and_only_arrivals_pay_and_end(
    steps, threshold, stop_speed, k, terminate, reward_type, bonus
):
    """Against a plain re-statement: success = d < threshold; arrival adds speed <=
    stop_speed; the bonus (dense) or the 0 reward (sparse) only on arrivals; the episode
    ends at k arrivals in a row when terminating; goal_terms batched = one by one."""
    task = ReachTask(reward_type, threshold, 0.01, bonus, terminate, k, stop_speed)
    task.start()
    streak, ever = 0, False
    stop = 1.0 if stop_speed is None else stop_speed
    steps = [(threshold if d == "threshold" else d, stop if v == "stop" else v) for d, v in steps]
    for d, speed in steps:
        success, done = task.record(d, speed)
        arrived = d < threshold and (stop_speed is None or speed <= stop_speed)
        streak = streak + 1 if arrived else 0
        ever = ever or d < threshold
        assert success == (d < threshold) and task.ever_success == ever
        assert done == (terminate and streak >= k)
        r_dist, r_succ = task.goal_terms(d, speed)
        if reward_type == "dense":
            assert r_dist == -d and r_succ == (bonus if arrived else 0.0)
        else:
            assert r_dist == (0.0 if arrived else -1.0) and r_succ == 0.0
    d = np.array([s[0] for s in steps])
    speed = np.array([s[1] for s in steps])
    batch = task.goal_terms(d, speed)
    one = [task.goal_terms(a, b) for a, b in zip(d, speed, strict=True)]
    np.testing.assert_array_equal(batch[0], [o[0] for o in one])
    np.testing.assert_array_equal(batch[1], [o[1] for o in one])
