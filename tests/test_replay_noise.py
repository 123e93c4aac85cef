import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train import replay
from train.noise import ou_update


def _rows(start, n):
    r = jnp.arange(start, start + n, dtype=jnp.float32)
    return replay.Transition(obs=jnp.tile(r[:, None], (1, 6)), action=jnp.tile(r[:, None], (1, 2)),
                             reward=r, next_obs=jnp.tile(r[:, None] + 0.5, (1, 6)), terminal=r % 2 == 0)


def test_ring_buffer_wraps_and_keeps_the_newest_rows():
    buf = replay.init(10)
    buf = replay.add(buf, _rows(0, 4))
    assert int(buf.size) == 4 and int(buf.cursor) == 4
    buf = jax.jit(replay.add)(buf, _rows(4, 8))  # 12 rows into 10: rows 0 and 1 overwritten
    assert int(buf.size) == 10 and int(buf.cursor) == 2
    np.testing.assert_array_equal(np.sort(np.asarray(buf.data.reward)), np.arange(2, 12))
    np.testing.assert_array_equal(np.asarray(buf.data.terminal), np.asarray(buf.data.reward) % 2 == 0)
    np.testing.assert_array_equal(buf.data.next_obs[:, 0], buf.data.reward + 0.5)


def test_sampling_is_uniform_over_written_rows_only():
    buf = replay.add(replay.init(100), _rows(0, 20))
    batch = replay.sample(buf, jax.random.key(0), 20000)
    counts = np.bincount(np.asarray(batch.reward).astype(int), minlength=100)
    assert counts[20:].sum() == 0
    assert abs(counts[:20] / 20000 - 0.05).max() < 0.01
    np.testing.assert_array_equal(batch.obs[:, 3], batch.reward)  # rows stay whole


def test_bad_sizes_are_rejected():
    with pytest.raises(ValueError, match="capacity"):
        replay.init(0)
    with pytest.raises(ValueError, match="does not fit"):
        replay.add(replay.init(3), _rows(0, 4))


def test_ou_noise_statistics():
    keys = jax.random.split(jax.random.key(0), 3000)

    def run(theta, sigma):
        def one(x, key):
            x = ou_update(x, jax.random.normal(key, x.shape), 0.0, theta, sigma)
            return x, x
        return jax.lax.scan(one, jnp.zeros(4000), keys)[1]  # (3000 steps, 4000 chains)

    x = np.asarray(run(0.2, 0.3))  # the paper's dw process
    assert abs(x[-1].mean()) < 0.03
    # Stationary variance of x' = (1 - theta) x + sigma z: sigma^2 / (1 - (1 - theta)^2) = 0.25.
    assert abs(x[-1].std() - 0.5) < 0.02
    lag1 = np.corrcoef(x[-2], x[-1])[0, 1]
    assert abs(lag1 - 0.8) < 0.03  # 1 - theta
    walk = np.asarray(run(0.0, 0.2))  # the paper's dv process: a random walk
    assert abs(walk[99].std() - 0.2 * np.sqrt(100)) < 0.1
