import subprocess
import sys
import textwrap

from conftest import with_devices

SCRIPT = textwrap.dedent(
    """
    import jax, jax.numpy as jnp, numpy as np
    from jaxnav import AutoReset, make_env, parallel
    from jaxnav.policies import follower

    assert jax.device_count() == 2
    env = AutoReset(make_env(), 8)  # one block of 8 envs per device

    def steps(batch):
        def one(b, _):
            return env.step(b, jax.vmap(follower)(b.state.obs)), ()
        return jax.lax.scan(one, batch, (), length=300)[0]

    keys = jax.random.split(jax.random.key(0), 2)
    mesh = parallel.env_mesh(16)
    sharded = jax.jit(parallel.per_device(steps, mesh))(
        jax.jit(jax.vmap(env.reset), out_shardings=parallel.device_sharding(mesh))(keys))
    single = jax.jit(jax.vmap(steps))(jax.jit(jax.vmap(env.reset))(keys))  # both blocks on one device
    assert len(sharded.state.obs.sharding.device_set) == 2
    for a, b in zip(jax.tree.leaves(sharded.state), jax.tree.leaves(single.state)):
        a, b = (jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x for x in (a, b))
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5)
    print("same")
    """
)


def test_two_devices_step_the_same_episodes_as_one():
    env = with_devices(2)
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("same")
