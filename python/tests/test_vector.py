"""`make_vec` against N single envs, next-step autoreset, threads and the shared buffer."""
import gymnasium as gym
import numpy as np

import warpzone


def test_vector_env_api():
    v = warpzone.make_vec("SuperMarioBros-1-1-v0", num_envs=3, num_threads=2)
    assert isinstance(v, gym.vector.VectorEnv)
    assert v.single_observation_space.shape == (4, 84, 84)
    assert v.observation_space.shape == (3, 4, 84, 84)
    assert v.action_space.shape == (3,) and v.num_threads == 2
    obs, info = v.reset(seed=0)
    assert obs.shape == (3, 4, 84, 84) and obs.dtype == np.uint8
    obs, r, term, trunc, info = v.step(v.action_space.sample())
    assert r.shape == term.shape == trunc.shape == (3,)
    assert info["x_pos"].shape == (3,) and info["_x_pos"].all()


def singles(n, steps, rng, **kw):
    envs = [warpzone.SuperMarioBrosEnv(target="1-1", actions="simple", frame_skip=4,
                                       max_pool=True, gray=True, resize=84, stack=4,
                                       one_life=True, **kw) for _ in range(n)]
    obs = [e.reset(seed=0)[0] for e in envs]
    return envs, np.stack(obs)


def test_vector_matches_single_envs_with_next_step_autoreset():
    n, steps = 3, 150
    v = warpzone.make_vec("SuperMarioBros-1-1-v0", num_envs=n, num_threads=2)
    envs, obs = singles(n, steps, None)
    vobs, _ = v.reset(seed=0)
    assert np.array_equal(vobs, obs)
    rng = np.random.default_rng(0)
    due = np.zeros(n, bool)
    ended = 0
    for _ in range(steps):
        a = rng.integers(7, size=n)
        vobs, vr, vterm, vtrunc, info = v.step(a)
        assert np.array_equal(info["reset"], due)
        for i, e in enumerate(envs):
            if due[i]:
                o, _ = e.reset()
                r, term, trunc = 0.0, False, False
            else:
                o, r, term, trunc, single_info = e.step(int(a[i]))
                assert info["x_pos"][i] == single_info["x_pos"]
            assert np.array_equal(vobs[i], o)
            assert abs(vr[i] - r) < 1e-5 and vterm[i] == term and vtrunc[i] == trunc
        due = vterm | vtrunc
        ended += int(due.sum())
        if due.any():
            assert info["_episode"][due].all() and (info["episode"]["l"][due] > 0).all()
    assert ended > 0, "no episode ended: the test does not cover autoreset"


def test_threads_do_not_change_results():
    out = []
    for threads in (1, 2):
        v = warpzone.make_vec("SuperMarioBros-1-1-v0", num_envs=4, num_threads=threads,
                              reward="peer-v7")
        v.reset(seed=1)
        rng = np.random.default_rng(1)
        rs = [v.step(rng.integers(7, size=4))[1] for _ in range(60)]
        out.append((np.array(rs), v.step(np.zeros(4, int))[0]))
    assert np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])


def test_copy_false_returns_the_live_buffer():
    v = warpzone.make_vec(num_envs=2, copy=False)
    a, _ = v.reset(seed=0)
    b = v.step([1, 1])[0]
    assert a is b and not b.flags.writeable
    c = warpzone.make_vec(num_envs=2).reset(seed=0)[0]
    c[0, 0, 0, 0] = 1  # copies are the caller's
