"""The networks: the Elman anticipation network with its faithful online rule, the
sonar experiments' abstraction network, and the MLP of the PPO and DQN learners."""
