"""f(x, u), A and B(x) of the model as fixed polynomials in a few factors: the hot path.

Every entry of B(x), of B(x) u and of the Jacobian is a signed sum of products of at most
five factors among [sin, cos] of the Euler angles, 1/cos(theta) and the inputs. Written
as tables once, a whole batch of filters is linearized with one gather, one product and
one matrix product, instead of some sixty small numpy calls (numpy's per-call overhead,
not arithmetic, is what a 6-state filter pays for). Tests check the tables against the
plain formulas in model.py.
"""

from functools import lru_cache

import numpy as np

from redimu_gcs.estimation.model import GRAVITY, WRAPPED, wrap_angle

# factor indices
ONE, SF, ST, SP, CF, CT, CP, ICT, AX, AY, AZ, P, Q, R = range(14)
MAX_FACTORS = 5


def _m(*factors, coeff=1.0):
    return {tuple(sorted(factors)): coeff}


def _add(*polys):
    out: dict = {}
    for p in polys:
        for k, v in p.items():
            out[k] = out.get(k, 0.0) + v
    return {k: v for k, v in out.items() if v != 0.0}


def _mul(a, b):
    out: dict = {}
    for ka, va in a.items():
        for kb, vb in b.items():
            k = tuple(sorted(ka + kb))
            out[k] = out.get(k, 0.0) + va * vb
    return out


def _scale(a, c):
    return {k: v * c for k, v in a.items()}


def _symbolic():
    """B (6x6), B u (6) and J = dA/dt-free Jacobian (6x6) as polynomials."""
    c = [[_add(_m(CT, CP)), _add(_m(SF, ST, CP), _m(CF, SP, coeff=-1)),
          _add(_m(CF, ST, CP), _m(SF, SP))],
         [_add(_m(CT, SP)), _add(_m(SF, ST, SP), _m(CF, CP)),
          _add(_m(CF, ST, SP), _m(SF, CP, coeff=-1))],
         [_m(ST, coeff=-1), _m(SF, CT), _m(CF, CT)]]
    e = [[_m(), _m(SF, ST, ICT), _m(CF, ST, ICT)],
         [{}, _m(CF), _m(SF, coeff=-1)],
         [{}, _m(SF, ICT), _m(CF, ICT)]]
    b = [[{} for _ in range(6)] for _ in range(6)]
    for i in range(3):
        for j in range(3):
            b[i][j] = c[i][j]
            b[3 + i][3 + j] = e[i][j]
    u = [_m(AX), _m(AY), _m(AZ), _m(P), _m(Q), _m(R)]
    bu = [_add(*(_mul(b[i][j], u[j]) for j in range(6))) for i in range(6)]
    jac = [[{} for _ in range(6)] for _ in range(6)]
    for i in range(3):
        # d(C a)/dphi = C (e1 x a) = C[:, 2] ay - C[:, 1] az
        jac[i][3] = _add(_mul(c[i][2], _m(AY)), _scale(_mul(c[i][1], _m(AZ)), -1.0))
    # d(C a)/dtheta = Rz Ry (e2 x Rx a): with v1 = sf ay + cf az,
    # t1 = ct v1 - st ax; column = (cp t1, sp t1, -st v1 - ct ax)
    v1 = _add(_m(SF, AY), _m(CF, AZ))
    t1 = _add(_mul(_m(CT), v1), _m(ST, AX, coeff=-1))
    jac[0][4] = _mul(_m(CP), t1)
    jac[1][4] = _mul(_m(SP), t1)
    jac[2][4] = _add(_mul(_m(ST, coeff=-1), v1), _m(CT, AX, coeff=-1))
    # d(C a)/dpsi = e3 x (C a)
    jac[0][5] = _scale(bu[1], -1.0)
    jac[1][5] = bu[0]
    qs_rc = _add(_m(Q, SF), _m(R, CF))
    qc_rs = _add(_m(Q, CF), _m(R, SF, coeff=-1))
    jac[3][3] = _mul(qc_rs, _m(ST, ICT))
    jac[3][4] = _mul(qs_rc, _m(ICT, ICT))
    jac[4][3] = _scale(qs_rc, -1.0)
    jac[5][3] = _mul(qc_rs, _m(ICT))
    jac[5][4] = _mul(qs_rc, _m(ST, ICT, ICT))
    return b, bu, jac


@lru_cache(maxsize=8)
def _tables(dt: float):
    """(factor indices (5, M) of the M monomials, coefficients (M, 36 + 6 + 36)) for step dt."""
    b, bu, jac = _symbolic()
    entries = ([b[i][j] for i in range(6) for j in range(6)] + bu
               + [_scale(jac[i][j], dt) for i in range(6) for j in range(6)])
    monomials = sorted({k for poly in entries for k in poly})
    index = {k: n for n, k in enumerate(monomials)}
    factors = np.full((len(monomials), MAX_FACTORS), ONE, dtype=np.intp)
    for k, n in index.items():
        assert len(k) <= MAX_FACTORS
        factors[n, : len(k)] = k
    coeff = np.zeros((len(monomials), len(entries)))
    for col, poly in enumerate(entries):
        for k, v in poly.items():
            coeff[index[k], col] = v
    return np.ascontiguousarray(factors.T), coeff


_EYE_FLAT = np.eye(6).ravel()


def linearize_poly(x: np.ndarray, u: np.ndarray, dt: float):
    """(f(x, u), A, B(x)) for x, u of shape (n, 6): model.predict_state, state_jacobian
    and input_matrix in one pass."""
    factors, coeff = _tables(float(dt))
    n = x.shape[0]
    f = np.empty((14, n))
    f[ONE] = 1.0
    angles = x[:, 3:6].T
    f[SF:SP + 1] = np.sin(angles)
    f[CF:CP + 1] = np.cos(angles)
    f[ICT] = 1.0 / f[CT]
    f[AX:] = u.T
    g = f.take(factors, axis=0)  # (5, M, n), each slice contiguous
    monomials = g[0] * g[1]
    for k in range(2, MAX_FACTORS):
        monomials *= g[k]
    values = monomials.T @ coeff
    b = values[:, :36].reshape(n, 6, 6)
    x_next = x + dt * values[:, 36:42]
    x_next[:, 2] += dt * GRAVITY
    x_next[:, WRAPPED] = wrap_angle(x_next[:, WRAPPED])
    a = (values[:, 42:] + _EYE_FLAT).reshape(n, 6, 6)
    return x_next, a, b
