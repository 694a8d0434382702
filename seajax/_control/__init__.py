"""Control: Riccati solvers, LQR/LQI, structure checks, the closed loop, cost measures."""
