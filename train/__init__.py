"""train: the PD expert, behaviour cloning and DDPG/TD3 (issues to come; nothing here yet)."""
