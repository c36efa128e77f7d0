"""What the thesis does with a trained network on a world: prediction error offline and
online, predictive control, Q-learning on the prediction-error reward, and recognition of
the path by a bank of networks."""
