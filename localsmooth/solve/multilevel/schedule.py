"""Which coarse levels a multilevel cycle visits (docs/design.md section 7)."""

from __future__ import annotations

import math

#: a fine sweep that gains more than this fraction of the previous one's gain has stalled
PROBE_RATIO = 0.9
#: coarse levels are not probed while the fine sweeps' geometric decay predicts fewer than
#: this many sweeps to the energy test: a probe (the hierarchy's set-up and a cycle over
#: every level) costs tens of fine sweeps, so it cannot pay then (LevelSchedule.sweeps_left)
PROBE_HORIZON = 30.0
#: untangling: every level joins once a sweep leaves more than this fraction of the folds
UNTANGLE_HALVING = 0.5
#: a coarse level stays in the cycle while its gain per unit of work is at least this
#: fraction of the fine sweeps'
PAYOFF = 0.5
#: the longest wait, in cycles, before a level that did not pay is probed again
MAX_WAIT = 16


class LevelSchedule:
    """Which coarse levels a multilevel cycle visits (coarsest first, then the fine
    sweeps).

    ``cycle='full'`` visits every level in every cycle. ``cycle='adaptive'`` decides
    from what each level paid: a level's *rate* is the decrease of ``I_h`` it
    achieved per unit of work (twice its support's quadrature points, the cost of
    its two passes), compared with the rate of the fine sweep in the same cycle
    (per point of the moving nodes' patches). Coarse levels are *probed* only once
    the fine sweeps stall, i.e. a fine sweep gains more than :data:`PROBE_RATIO` of
    what the previous one gained (a smooth, mesh-wide distortion: the ratio is
    about 1; local distortion: the ratio stays well below until convergence) and
    the gains, decaying at that ratio, would take at least :data:`PROBE_HORIZON` more
    sweeps to meet the energy test (:meth:`sweeps_left`); the hierarchy is built at the
    first probe. Once coarse levels have been used,
    convergence (the stopping rule) reached after a cycle that left levels out is
    only accepted when a following cycle over every level meets it as well. A level stays in the cycle while its
    rate is at least :data:`PAYOFF` times the fine rate; after a visit that did not
    pay it waits 1, 2, 4, ... cycles (up to :data:`MAX_WAIT`) before the next probe.
    All quantities are sums in a fixed order, so the schedule, like the sweeps,
    does not depend on the number of threads. In the untangle phase the first sweeps
    are fine sweeps; once a sweep leaves more than :data:`UNTANGLE_HALVING` of the
    previous sweep's inverted points (the folds are not local), every level is visited
    in every remaining untangle cycle: the penalised functional changes with ``eps``
    from sweep to sweep, so rates are not comparable there, and coarse moves are what
    spreads a folded mesh out (the collapsed annulus of the paper's section 6.3
    unfolds in 2 to 4 cycles at every size against 21 to 314 single-level sweeps).
    The first sweep of the smooth phase after untangling is not rated: its change of
    the monitored energy spans the switch from the penalised to the barrier functional,
    and counting it made the stall test probe the coarse levels at once.
    """

    def __init__(self, build, max_levels: int, fine_cost, cycle: str = "adaptive",
                 n_inverted: int = 0, energy_tol: float = 0.0):
        self._build = build
        self._energy_tol = energy_tol  # of the stopping rule; 0: no energy test (no horizon)
        self._energy = None  # I_h of the last rated record
        self.max_levels = max_levels
        self.cycle = cycle
        self.hier = None
        self.n = 0
        self._fine_cost = fine_cost  # called when a coarse level is first rated (the Smoother caches it)
        self.fine_gains: list = []
        self._full_next = False
        self._untangle_slow = False
        self._inverted = n_inverted  # of the input, then of the last untangle sweep
        self._phase = "smooth"  # of the previous record

    @property
    def fine_cost(self) -> float:
        """Work of one fine sweep (quadrature points over the moving nodes' patches)."""
        return max(1.0, float(self._fine_cost()))

    def _ensure(self):
        if self.hier is None:
            self.hier = self._build()
            self.n = min(self.max_levels, self.hier.n_levels) - 1
            self.costs = [2.0 * max(1.0, float(lev.dof_points.sum())) for lev in self.hier.levels[: self.n]]
            self.active = [False] * self.n
            self.next_probe = [0] * self.n
            self.wait = [1] * self.n
        return self.n

    def confirmed(self, visited_levels: int) -> bool:
        """Whether convergence seen after a cycle of ``visited_levels`` levels stands;
        if not (coarse levels were left out), the next cycle visits every level."""
        if self.hier is None or visited_levels >= self.n + 1:
            return True  # no coarse level was ever needed, or all were visited
        self._full_next = True
        return False

    def levels_for(self, k: int, phase: str) -> tuple:
        if phase != "smooth" and self.cycle != "full" and not self._untangle_slow:
            return ()
        if phase != "smooth" or self.cycle == "full" or self._full_next:
            self._full_next = False
            return tuple(range(self._ensure() - 1, -1, -1))
        g = self.fine_gains
        slow = len(g) >= 2 and g[-1] > PROBE_RATIO * g[-2] and self.sweeps_left() >= PROBE_HORIZON
        if self.hier is None and not slow:
            return ()
        return tuple(i for i in range(self._ensure() - 1, -1, -1)
                     if self.active[i] or (slow and k >= self.next_probe[i]))

    def sweeps_left(self) -> float:
        """Fine sweeps until one gains less than ``energy_tol * I_h`` (the stopping rule's
        energy test), if every sweep gains ``r`` times what the previous one gained, with
        ``r`` the ratio of the last two rated gains: ``log(energy_tol I_h / g) / log(r)``;
        infinite if the gains do not decay, if there is no energy test or no rated energy."""
        g = self.fine_gains
        if len(g) < 2 or self._energy is None or not self._energy_tol > 0.0:
            return math.inf
        stop = self._energy_tol * abs(self._energy)
        r = g[-1] / g[-2] if g[-2] > 0.0 else math.inf
        if not r < 1.0 or not stop > 0.0:
            return math.inf
        if g[-1] <= stop:
            return 0.0
        return math.log(stop / g[-1]) / math.log(r)

    def update(self, k: int, phase: str, visited, gains, fine_gain: float, n_inverted: int = 0,
               n_fine: int = 1, energy: float | None = None) -> None:
        """Rate the record ``k``: ``gains`` of the coarse levels ``visited``, and
        ``fine_gain`` of its ``n_fine`` fine sweeps (compared per sweep); ``energy`` is
        the record's ``I_h`` (for :meth:`sweeps_left`)."""
        self._energy = energy
        switched, self._phase = self._phase != phase, phase
        if phase != "smooth":
            self.fine_gains = []
            # coarse levels join the untangle phase once a sweep fails to halve the folds
            self._untangle_slow = self._untangle_slow or n_inverted > UNTANGLE_HALVING * self._inverted
            self._inverted = n_inverted
            return
        if switched:
            return  # its energy change is not a gain of the barrier functional alone
        self.fine_gains.append(max(0.0, fine_gain) / n_fine)
        if not visited:
            return
        fine_rate = max(0.0, fine_gain) / (n_fine * self.fine_cost)
        for i, g in zip(visited, gains):
            if g > 0.0 and g / self.costs[i] >= PAYOFF * fine_rate:
                self.active[i], self.wait[i] = True, 1
            else:
                self.active[i] = False
                self.next_probe[i] = k + self.wait[i]
                self.wait[i] = min(2 * self.wait[i], MAX_WAIT)
