"""Rotation matrices of Appendix A and the Euler-rate map of (4.12).

All functions accept CasADi symbols (SX/MX) or numbers; with numbers they
return numpy arrays.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["rot_x", "rot_y", "rot_z", "rotation_matrix", "euler_rate_matrix", "skew"]


def _lib(angle):
    return ca if isinstance(angle, ca.SX | ca.MX | ca.DM) else np


def _matrix(rows, symbolic: bool):
    if symbolic:
        return ca.vertcat(*[ca.horzcat(*row) for row in rows])
    return np.array(rows, dtype=float)


def rot_x(angle):
    """Rotation about the first axis, (A.1).

    Parameters
    ----------
    angle : float or casadi.SX/MX/DM
        Angle [rad].

    Returns
    -------
    numpy.ndarray or casadi matrix
        3 x 3, of the same kind as ``angle``.
    """
    m = _lib(angle)
    c, s = m.cos(angle), m.sin(angle)
    return _matrix([[1, 0, 0], [0, c, -s], [0, s, c]], m is ca)


def rot_y(angle):
    """Rotation about the second axis, (A.2).

    Parameters
    ----------
    angle : float or casadi.SX/MX/DM
        Angle [rad].

    Returns
    -------
    numpy.ndarray or casadi matrix
        3 x 3, of the same kind as ``angle``.
    """
    m = _lib(angle)
    c, s = m.cos(angle), m.sin(angle)
    return _matrix([[c, 0, s], [0, 1, 0], [-s, 0, c]], m is ca)


def rot_z(angle):
    """Rotation about the third axis, (A.3).

    Parameters
    ----------
    angle : float or casadi.SX/MX/DM
        Angle [rad].

    Returns
    -------
    numpy.ndarray or casadi matrix
        3 x 3, of the same kind as ``angle``.
    """
    m = _lib(angle)
    c, s = m.cos(angle), m.sin(angle)
    return _matrix([[c, -s, 0], [s, c, 0], [0, 0, 1]], m is ca)


def rotation_matrix(delta):
    """W R_R = Rz(gamma) Ry(beta) Rx(alpha) for delta = (alpha, beta, gamma).

    The same order as the body frame's (3.3), ERRATA E1; used by (4.5).

    Parameters
    ----------
    delta : array_like or casadi.SX/MX/DM
        The frame's angles (alpha, beta, gamma) [rad] about x, y and z.

    Returns
    -------
    numpy.ndarray or casadi matrix
        The 3x3 rotation from the frame to the world (symbolic for symbolic input).

    Examples
    --------
    >>> import numpy as np, formation_blocks as fb
    >>> (fb.rotation_matrix([np.pi / 2, 0.0, 0.0]) @ [0.0, 1.0, 0.0]).round(12)
    array([0., 0., 1.])
    """
    alpha, beta, gamma = delta[0], delta[1], delta[2]
    if isinstance(alpha, ca.SX | ca.MX | ca.DM):
        return ca.mtimes([rot_z(gamma), rot_y(beta), rot_x(alpha)])
    return rot_z(gamma) @ rot_y(beta) @ rot_x(alpha)


def euler_rate_matrix(delta):
    """W R_E of (4.12): the world-frame angular velocity is omega = W R_E(delta) d(delta)/dt.

    Parameters
    ----------
    delta : array_like or casadi vector
        Attitude (alpha, beta, gamma) [rad], ERRATA E1.

    Returns
    -------
    numpy.ndarray or casadi matrix
        3 x 3, of the same kind as ``delta``.
    """
    beta, gamma = delta[1], delta[2]
    m = _lib(beta)
    cb, sb, cg, sg = m.cos(beta), m.sin(beta), m.cos(gamma), m.sin(gamma)
    return _matrix([[cg * cb, -sg, 0], [sg * cb, cg, 0], [-sb, 0, 1]], m is ca)


def skew(d):
    """Cross-product matrix [d]x, so that [d]x v = d x v.

    Parameters
    ----------
    d : array_like or casadi vector
        Three components.

    Returns
    -------
    numpy.ndarray or casadi matrix
        3 x 3, skew-symmetric, of the same kind as ``d``.
    """
    symbolic = isinstance(d, ca.SX | ca.MX | ca.DM)
    return _matrix([[0, -d[2], d[1]], [d[2], 0, -d[0]], [-d[1], d[0], 0]], symbolic)
