"""Independent oracles shared by several test files (python-control, NumPy)."""

import control
import numpy as np


def pso_task_reference(q, rw):
    """The PSO-LQR task cost with python-control's `lqr` and `forced_response`."""
    M1 = M2 = M3 = 0.2
    k, C1, C2 = 50e3, 0.01, 0.01
    mo = M2 + M3
    A = np.array(
        [
            [0, 1, 0, 0],
            [-4 * k / M1, -2 * C1 / M1, 4 * k / M1, 2 * C1 / M1],
            [0, 0, 0, 1],
            [4 * k / mo, 2 * C1 / mo, -4 * k / mo, -(2 * C1 + C2) / mo],
        ]
    )
    Aa = np.zeros((5, 5))
    Aa[:4, :4] = A
    Aa[4, 2] = 1
    Ba = np.array([[0], [1 / M1], [0], [0], [0.0]])
    Bw = np.zeros((5, 2))
    Bw[3, 1] = 1 / mo
    Bw[4, 0] = -1
    K, _, _ = control.lqr(Aa, Ba, q * np.eye(5), rw * 1e-6)
    t = np.arange(1001) * 1e-3
    w = np.vstack([0.02 * np.ones_like(t), 2.1 * 9.81 * np.sin(np.pi / 6 + 2 * np.pi / 3 * t)])
    sys = control.ss(Aa - Ba @ K, Bw, np.vstack([[0, 0, 1, 0, 0], -K]), [[-1, 0], [0, 0]])
    y = control.forced_response(sys, t, w).outputs
    return 1e-3 * (np.sum(y[0] ** 2) + 1e-9 * np.sum(y[1] ** 2)), (Aa, Ba, Bw, np.asarray(K))
