"""train: the PD tuner, behaviour cloning, DDPG/TD3 and the shared evaluation (the PD expert
itself is `jaxnav.policies`)."""
