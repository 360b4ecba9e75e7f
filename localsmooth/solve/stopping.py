"""The stopping rules, checked by the global monitor after every iteration.

* ``criterion='qmin'``: the paper's rule, ``|Q_min(k) - Q_min(k-1)| < tol``;
* ``criterion='energy'``: ``I_h(k-1) - I_h(k) < energy_tol * I_h(k)``;
* ``criterion='both'`` (default): both of the above hold;
* an iteration in which no node moved (a fixed point) always stops;
* ``max_iterations`` stops without convergence (reported, not an error).

``tol=0`` disables the convergence tests: exactly ``max_iterations`` iterations run.
Only iterations of the smooth phase that follow one of the smooth phase are judged.
"""

from __future__ import annotations


def converged(cur, prev, criterion: str, tol: float, energy_tol: float) -> str | None:
    """The reason to stop after record ``cur`` (``prev`` the record before it), or
    ``None``."""
    if prev.phase != "smooth":
        return None
    if cur.moved == 0:
        return "stationary"
    if tol == 0:
        return None
    q_ok = abs(cur.q_min - prev.q_min) < tol
    e_ok = (prev.energy - cur.energy) < energy_tol * abs(cur.energy)
    if criterion == "qmin" and q_ok:
        return "qmin"
    if criterion == "energy" and e_ok:
        return "energy"
    if criterion == "both" and q_ok and e_ok:
        return "both"
    return None
