"""What an MPC backend (``qp_osqp.py``, ``riccati_ipm.py``) returns for one QP."""

from dataclasses import dataclass

import numpy as np


@dataclass
class QPAnswer:
    """One backend solve: the planned jerks, or None, and how they were found."""

    jerks: np.ndarray | None  # [m/s^3] u_0..u_{N-1}; None if the solver failed
    status: str  # solver that produced them, or why none did
    iterations: int  # solver iterations (OSQP's ADMM and clarabel's, or the interior point's)
    polished: bool = False  # OSQP only: polishing succeeded and the answer was certified
    rough_jerks: np.ndarray | None = None  # OSQP only: an uncertified answer (last resort)
