# Concatenate [mean, log var] of every expert (zeros when missing) + a presence-indicator vector
# -> MLP (hidden, hidden) -> Gaussian (mean, softplus variance).
name: concat
hidden: 512
