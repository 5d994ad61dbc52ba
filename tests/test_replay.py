"""Replay: wraparound, sampling bounds, episode masks, against a Python list reference."""

import jax
import jax.numpy as jnp
import numpy as np

from gem_mjx import replay

N, ROWS, OBS, ACT, H = 2, 20, 1, 1, 3


def simulate(steps, episode_lengths):
    """Drive the buffer like the train loop; obs carry a unique id; return state and reference rows."""
    state = replay.init_replay(N, ROWS, OBS, ACT)
    counter = [0]
    ref = [[] for _ in range(N)]  # per env: list of (obs_id, first, action, terminated, truncated, planned)

    def new_obs():
        counter[0] += 1
        return counter[0]

    obs = np.array([new_obs() for _ in range(N)], np.float32)
    state = replay.add_first(state, jnp.asarray(obs[:, None]))
    for e in range(N):
        ref[e].append((obs[e], True, 0.0, False, False, False))
    t_in_episode = np.zeros(N, int)
    add = jax.jit(replay.add_step)
    for step in range(steps):
        t_in_episode += 1
        action = np.array([step + 0.5 + 100 * e for e in range(N)], np.float32)
        reached = np.array([new_obs() for _ in range(N)], np.float32)
        done = np.array([t_in_episode[e] >= episode_lengths[e] for e in range(N)])
        terminated = done & (np.arange(N) == 0)  # env 0 terminates, env 1 is truncated
        truncated = done & ~terminated
        planned = step % 3 != 0  # like the seed phase, some steps were not planned
        nxt = np.where(done, np.array([new_obs() for _ in range(N)], np.float32), reached)
        state = add(state, reached_obs=jnp.asarray(reached[:, None]), action=jnp.asarray(action[:, None]),
                    reward=jnp.asarray(action * 2), terminated=jnp.asarray(terminated), truncated=jnp.asarray(truncated),
                    plan_mean=jnp.asarray(action[:, None] * 3), plan_std=jnp.asarray(action[:, None] * 4),
                    planned=jnp.asarray(planned), done=jnp.asarray(done), next_obs=jnp.asarray(nxt[:, None]))
        for e in range(N):
            ref[e].append((reached[e], False, action[e], terminated[e], truncated[e], planned))
            if done[e]:
                ref[e].append((nxt[e], True, 0.0, False, False, False))
                t_in_episode[e] = 0
    return state, ref


def test_wraparound_keeps_the_newest_rows():
    state, ref = simulate(30, episode_lengths=(7, 11))
    for e in range(N):
        assert int(state.written[e]) == len(ref[e])
        assert len(ref[e]) > ROWS  # wrapped
        for absolute in range(len(ref[e]) - ROWS, len(ref[e])):
            slot = absolute % ROWS
            obs_id, first, action, term, trunc, planned = ref[e][absolute]
            assert float(state.obs[e, slot, 0]) == obs_id
            assert bool(state.first[e, slot]) == first
            assert float(state.action[e, slot, 0]) == action
            assert bool(state.terminated[e, slot]) == term and bool(state.truncated[e, slot]) == trunc
            assert bool(state.planned[e, slot]) == planned
            if not first:
                assert float(state.plan_mean[e, slot, 0]) == 3 * action
                assert float(state.reward[e, slot]) == 2 * action


def test_samples_are_consecutive_valid_windows_with_episode_masks():
    state, ref = simulate(30, episode_lengths=(7, 11))
    batch = jax.jit(replay.sample, static_argnums=(2, 3))(state, jax.random.PRNGKey(0), 512, H)
    assert batch.obs.shape == (H + 1, 512, OBS) and batch.action.shape == (H, 512, ACT)
    assert batch.mask.shape == (H, 512)
    ids = {row[0]: (e, i) for e in range(N) for i, row in enumerate(ref[e])}
    starts = set()
    for b in range(512):
        e, i0 = ids[float(batch.obs[0, b, 0])]
        starts.add((e, i0))
        assert len(ref[e]) - ROWS <= i0 <= len(ref[e]) - H - 1  # inside the ring, window fits
        alive = 1.0
        for t in range(H):
            obs_id, first, action, term, _, planned = ref[e][i0 + t + 1]
            assert float(batch.obs[t + 1, b, 0]) == obs_id
            assert float(batch.action[t, b, 0]) == action and bool(batch.terminated[t, b]) == term
            assert bool(batch.planned[t, b]) == planned
            alive = alive * (not first)
            assert float(batch.mask[t, b]) == alive
    # Every valid start of both envs is reachable.
    assert len(starts) == N * (ROWS - H)


def test_sampling_before_enough_data_is_fully_masked():
    state = replay.add_first(replay.init_replay(N, ROWS, OBS, ACT), jnp.ones((N, OBS)))
    batch = replay.sample(state, jax.random.PRNGKey(0), 16, H)
    assert float(batch.mask.sum()) == 0.0


def test_memory_estimate():
    assert replay.rows_per_env(1_000_000, 16) == 62_500
    assert replay.rows_per_env(10, 3) == 4
    nbytes = replay.replay_bytes(1_000_000, 16, 67, 21)
    assert 1_000_000 * 4 * (67 + 63) < nbytes < 1_000_000 * 4 * (67 + 64 + 2)
