"""Design beyond the paper: safety envelope, observers/LQG, deployable discrete
controllers, and co-design of the spring and lead with the LQR weights."""
