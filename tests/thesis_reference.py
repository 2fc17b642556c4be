"""Reference formulas typed from the thesis, shared by several test modules."""

import math

import numpy as np


def appendix_A_B(x, mu=200.0, mv=250.0, mr=80.0, du=170.0, dv=100.0, dr=50.0):
    """The linearisation as typed in appendix A lines 64–75 (diagonal M, linear D):
    A (6, 6) = df/dx and B (6, 3) = df/dtau at the state x."""
    psi, u, v, r = x[2:]
    c, s = math.cos(psi), math.sin(psi)
    A = np.array([
        [0, 0, -v * c - u * s, c, -s, 0],
        [0, 0, u * c - v * s, s, c, 0],
        [0, 0, 0, 0, 0, 1],
        [0, 0, 0, -du / mu, mv * r / mu, mv * v / mu],
        [0, 0, 0, -mu * r / mv, -dv / mv, -mu * u / mv],
        [0, 0, 0, (mu - mv) * v / mr, (mu - mv) * u / mr, -dr / mr]])
    B = np.zeros((6, 3))
    B[3:, :] = np.diag([1 / mu, 1 / mv, 1 / mr])
    return A, B
