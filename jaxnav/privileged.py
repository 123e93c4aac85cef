"""What a critic may read of the true state beside the observation: an asymmetric actor-critic
(Pinto et al. 2018) trains the actor on the robot's observation and the critic on more.

`features(params, sim)` is one episode's privileged readings in the robot's frame: the followed
person's true position and velocity and where its walk puts them `AHEAD_S` later, the `OTHERS`
nearest others' positions and velocities (nearest first; a missing one far ahead and still), the
time since the box was last on the person and whether it is now. Only a critic reads them: the
actor, which the robot runs, sees the env's observation alone.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxnav import lidar, pedestrian
from jaxnav.env import Params, Sim, _on_map

OTHERS = 4  # the nearest others a critic reads
AHEAD_S = 2.0  # s: where the person's walk puts them this much later
ABSENT_M = 10.0  # m ahead of the robot: where a missing other reads (still)

NAMES = (("true_person_x", "true_person_y", "true_person_vx", "true_person_vy", "true_ahead_x", "true_ahead_y")
         + tuple(f"true_other{k}_{q}" for k in range(1, OTHERS + 1) for q in ("x", "y", "vx", "vy"))
         + ("true_lost_s", "true_on_person"))
"""The privileged readings, in `features`' order; `train.networks.SCALES` normalises each."""


def _rotated(pose, vx, vy):
    """A world-frame velocity in the robot's frame (`lidar.to_frame` without the translation)."""
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    return c * vx + s * vy, c * vy - s * vx


def features(params: Params, sim: Sim) -> jnp.ndarray:
    """(len(NAMES),) the privileged readings of one episode's state `sim` (vmap for a batch)."""
    params = _on_map(params, sim.world_id)
    pose = sim.pose
    person = pedestrian.locate(params.world, sim.ped_s, sim.ped_v, params.person.ped_stride)
    later = pedestrian.locate(params.world, sim.ped_s + sim.ped_v * AHEAD_S, sim.ped_v, params.person.ped_stride)
    rows = [lidar.to_frame(*person.xy, pose), _rotated(pose, *person.velocity), lidar.to_frame(*later.xy, pose)]
    if sim.crowd is None:
        xs, ys = jnp.full(OTHERS, ABSENT_M), jnp.zeros(OTHERS)
        vxs = vys = jnp.zeros(OTHERS)
    else:
        xs, ys = lidar.to_frame(sim.crowd.xy[:, 0], sim.crowd.xy[:, 1], pose)
        vxs, vys = _rotated(pose, sim.crowd.velocity[:, 0], sim.crowd.velocity[:, 1])
        far = jnp.hypot(xs, ys)
        if sim.crowd.present is not None:
            far = jnp.where(sim.crowd.present, far, jnp.inf)
        order = jnp.argsort(far)
        pad = max(0, OTHERS - xs.shape[0])
        missing = jnp.concatenate([~jnp.isfinite(far[order]), jnp.ones(pad, bool)])[:OTHERS]
        nearest = [jnp.concatenate([q[order], jnp.zeros(pad)])[:OTHERS] for q in (xs, ys, vxs, vys)]
        xs, ys, vxs, vys = (jnp.where(missing, fill, q) for q, fill in zip(nearest, (ABSENT_M, 0.0, 0.0, 0.0)))
    others = jnp.stack([xs, ys, vxs, vys], -1).reshape(-1)
    lost_s = sim.lost_steps * params.robot.dt
    on_person = (sim.box_on == 0).astype(jnp.float32)
    return jnp.concatenate([jnp.stack([q for pair in rows for q in pair]), others, jnp.stack([lost_s, on_person])])
