"""The simulated 2017 Prius: the *plant*. Controllers must never import from here (they see only
``VehicleState``); the one documented exception is ``quasistatic`` for the DP benchmark."""
