"""The path-following task in each world, with a trained anticipation network: as gymnax
environments whose online prediction error is the reward, for any learner (`follow`,
`sonar_follow`; protocol §3, §5), and as the protocol's predictive-control drives and
Q-learning episodes with their reports along the path (`grid_path`, `sonar_route`).
Unlike `jaxloc.envs`, a task knows the network and the path; it knows nothing of the
learners that run on it."""
