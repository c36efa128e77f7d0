"""Tasks as gymnax environments: a world together with a trained anticipation network,
whose online prediction error is the reward (protocol §3, §5). Unlike `jaxloc.envs`, a
task knows the network; it knows nothing of the learners that run on it."""
