"""What the algorithm families share: per-agent layers, mixers, replay buffers, message
aggregators, the trajectory GRU, the fused CPU kernels (with their one backend switch) and the
checks of every hyperparameter."""
