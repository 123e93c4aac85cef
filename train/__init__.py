"""train: the PD tuner, behaviour cloning, DDPG/TD3, checkpoints, the shared evaluation, the
controllers-by-maps matrix and the actor's export (the PD expert itself is `jaxnav.policies`)."""
