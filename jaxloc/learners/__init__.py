"""Learners in the PureJaxRL manner for any gymnax environment, such as the tasks of
`jaxloc.tasks`: each is one `make_train(config, env)` whose `train(key, env_params)` is
jittable and vmaps over agents (each with its own `env_params`). `jaxloc.algorithms.rl` keeps the
thesis' own online Q-learning."""
