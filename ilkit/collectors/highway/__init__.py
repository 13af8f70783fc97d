"""highway-env driving: scenarios, ego, world-frame context features, risk labels and the privileged expert."""
