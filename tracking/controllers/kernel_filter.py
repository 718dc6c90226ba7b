"""The safety filter on a computed safe set (``safety.method = "kernel"``): any controller,
its control kept while the robot provably stays in the robust viability kernel
(:mod:`tracking.controllers.kernel`), replaced otherwise.

**Least restrictive.** The nominal control is kept when the box of its successor (the
plant model's exact prediction from the measured state and the command applied over the
last period, ± the kernel's disturbance box) touches only kernel cells, and, on a plant
whose body moves continuously, the swept path inside the period keeps clear (sampled as
the sampled filter does: :func:`tracking.controllers.safety.swept`, the
:class:`~tracking.controllers.safety.ClearanceCheck`'s samples and chord sag). A cell is
the points nearest its node, so the grid's resolution is the extra margin. Otherwise the
admissible control nearest the nominal one (range-normalised) among the kernel's control
grid and the sampled filter's candidates. On a lagged model (MuJoCo) a control on the
kernel's previous-command nodes is checked against the kernel and any other against its
entry set (the kernel grown back by one step of the lag of an off-node command).

**Outside the kernel** (a start there, or a noise draw beyond the box) no control may be
admissible: the filter then applies the control whose successor box, grown by
``GROW`` cells, holds the largest share of kernel cells (ties: the clearest, then the
nearest the nominal), and says so once per run on the ``tracking`` logger. Each replaced
control counts as an intervention.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from typing import Any

import numpy as np

from tracking.controllers.base import Controller, Wrapper
from tracking.controllers.clearance import ClearancePolicy
from tracking.controllers.kernel import (
    Kernel,
    KernelSpec,
    control_grid,
    kernel_for,
    leave_probability,
    model_error,
    prev_cell,
)
from tracking.controllers.kernel_grid import prev_cell_one
from tracking.controllers.safe_probability import (
    ProbabilitySpec,
    probability_for,
    share_at_least,
)
from tracking.controllers.safety import ClearanceCheck, SafetyOptions, filter_delta, swept
from tracking.plants.prediction import PlantModel
from tracking.problem.scenario import Scenario

GROW = 3  # cells the successor box is grown by to rank controls outside the kernel
NEAREST_FIRST = 8  # replacement candidates checked one by one first (while that pays)


def box_cells(kernel: Kernel, cells: np.ndarray, y: np.ndarray, p: np.ndarray,
              grow: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """For each successor pose ``y`` (M, 3) with previous-command cell ``p`` (M,): how many
    cells its disturbance box (grown by ``grow`` cells in x and y) touches, and how many of
    them are in ``cells`` (a kernel's viable or entry array); outside the grid counts as
    touched and not in it."""
    h = np.array([kernel.hx, kernel.hy, kernel.htheta])
    origin = np.array([kernel.x[0], kernel.y[0], -math.pi])
    d = (y - origin) / h
    r = np.asarray(kernel.box) / h + np.array([grow, grow, 0.0])
    lo = np.ceil(d - r - 0.5 + 1e-9).astype(int)
    L = (np.floor(d + r + 0.5 - 1e-9).astype(int) - lo + 1)
    Lm = L.max(axis=0)
    ax = [lo[:, a, None] + np.arange(Lm[a]) for a in range(3)]  # (M, La)
    ok = [np.arange(Lm[a]) < L[:, a, None] for a in range(3)]
    nx, ny, nt = len(kernel.x), len(kernel.y), len(kernel.theta)
    ii = ax[0][:, :, None, None]
    jj = ax[1][:, None, :, None]
    tt = ax[2][:, None, None, :] % nt
    mask = ok[0][:, :, None, None] & ok[1][:, None, :, None] & ok[2][:, None, None, :]
    inside = (ii >= 0) & (ii < nx) & (jj >= 0) & (jj < ny)
    got = cells[p[:, None, None, None], tt, np.clip(ii, 0, nx - 1), np.clip(jj, 0, ny - 1)]
    good = got & inside & mask
    return mask.sum(axis=(1, 2, 3)), good.sum(axis=(1, 2, 3))


def box_inside(kernel: Kernel, cells: np.ndarray, y: np.ndarray, p: int) -> bool:
    """:func:`box_cells` for one successor pose ``y`` (3,): True when its disturbance box
    touches only cells of ``cells`` (the filter's hot path, in slices)."""
    out = []
    for a, (origin, h, n) in enumerate(((kernel.x[0], kernel.hx, len(kernel.x)),
                                        (kernel.y[0], kernel.hy, len(kernel.y)),
                                        (-math.pi, kernel.htheta, len(kernel.theta)))):
        d, r = (float(y[a]) - origin) / h, kernel.box[a] / h
        lo, hi = math.ceil(d - r - 0.5 + 1e-9), math.floor(d + r + 0.5 - 1e-9)
        if a < 2 and (lo < 0 or hi >= n):
            return False
        out.append((lo, hi))
    (i0, i1), (j0, j1), (t0, t1) = out
    nt = len(kernel.theta)
    return all(cells[p, t % nt, i0:i1 + 1, j0:j1 + 1].all() for t in range(t0, t1 + 1))


class KernelFilter(Wrapper):
    """Any controller under the kernel filter (module docstring). Like
    :class:`~tracking.controllers.safety.SafetyFilter` it takes the wrapped controller's
    name, passes the applied command on, and adds a ``safety`` table to ``info()`` and the
    ``interventions`` to ``counters()``."""

    Options = SafetyOptions
    LABEL = "safety kernel"  # how its messages name the filter

    def __init__(self, inner: Controller, options: SafetyOptions | None = None):
        super().__init__(inner, options)
        self.outside_steps = 0

    def reset(self, scenario: Scenario, model: PlantModel | None = None) -> None:
        super().reset(scenario, model)
        o = self.options
        self.margin = ClearancePolicy.from_options(scenario, safety=o).kernel_margin()
        self._make_set(scenario)
        self.check = ClearanceCheck(scenario, self.model,
                                    dataclasses.replace(o, margin=self.margin))
        self._path_need = model_error(self.model)[0] + self.check.sag
        self._grid = control_grid(scenario, self.spec) if not \
            self.model.uses_previous_command else self.kernel.prev
        self._scale = 1.0 / (scenario.robot.u_max - scenario.robot.u_min)
        self.outside_steps = 0
        self._warned = False
        self._head_first = True  # _nearest_admissible: the nearest few first

    def _make_set(self, scenario: Scenario) -> None:
        """The safe set the filter keeps the robot in (``self.kernel``): here the robust
        viability kernel."""
        self.spec = KernelSpec(k=self.options.k, margin=self.margin)
        self.kernel = kernel_for(scenario, self.model, self.spec)

    def _fits(self, y: np.ndarray, p: np.ndarray, node: np.ndarray) -> np.ndarray:
        """For successors ``y`` (M, 3) with previous-command cells ``p``: True where the
        disturbance box lies in the kernel (its entry set where not ``node``)."""
        kern = self.kernel
        ok = np.zeros(len(y), dtype=bool)
        for cells, sel in ((kern.viable, node), (kern.entry, ~node)):
            if sel.any():
                n, good = box_cells(kern, cells, y[sel], p[sel])
                ok[sel] = good == n
        return ok

    def _fits_one(self, y: np.ndarray, p: int, node: bool) -> bool:
        """:meth:`_fits` for one successor, in slices (the hot path)."""
        kern = self.kernel
        return box_inside(kern, kern.viable if node else kern.entry, y, p)

    def _outside_score(self, y: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Outside the set, how near each successor is to it: the share of kernel (entry)
        cells in its disturbance box grown by GROW cells."""
        n, good = box_cells(self.kernel, self.kernel.entry, y, p, grow=GROW)
        return good / np.maximum(n, 1)

    def _successors(self, state: np.ndarray, U: np.ndarray):
        """Each control's successor pose (M, 3), its previous-command cell, whether it is a
        kernel node (then judged on the kernel, else on its entry set), and whether its swept
        path keeps clear."""
        kern = self.kernel
        p = prev_cell(kern.prev, kern.prev_shape, U)
        node = np.all(np.abs(kern.prev[p] - U) < 1e-9, axis=-1)
        if not self.model.uses_previous_command:
            node[:] = True
        if self.model.swept:
            P = swept(self.model, state, U, self.u_prev, self.check.dt, self.check.n)
            path_ok = (self.check.clearance(P[:, :-1, :2]).min(axis=-1) - self.margin
                       >= self._path_need) if P.shape[1] > 1 else np.ones(len(U), bool)
            return P[:, -1, :], p, node, path_ok
        up = np.broadcast_to(self.u_prev, U.shape)
        y = self.model.step(np.broadcast_to(state, (len(U), 3)), U, up, self.check.dt)
        return y, p, node, np.ones(len(U), bool)

    def admissible(self, state: np.ndarray, U: np.ndarray) -> np.ndarray:
        """True for each control of ``U`` (M, 2) whose successor box lies in the kernel
        (entry set for an off-node control of a lagged model) and whose path keeps clear."""
        y, p, node, path_ok = self._successors(state, U)
        return self._fits(y, p, node) & path_ok

    def _nominal_ok(self, state: np.ndarray, u: np.ndarray) -> bool:
        """:meth:`admissible` for the nominal control alone, on plain numbers where it
        can (the hot path: the same test as :meth:`_successors` and :meth:`_fits`)."""
        kern = self.kernel
        if self.model.swept:
            P = self.model.path_array(state, u, self.u_prev, self.check.dt, self.check.n)
            if any(self.check.clearance_one(float(q[0]), float(q[1])) - self.margin
                   < self._path_need for q in P[:-1]):
                return False
            p = prev_cell_one(kern.prev, kern.prev_shape, u)
            node = (not self.model.uses_previous_command
                    or (abs(kern.prev[p, 0] - u[0]) < 1e-9 and abs(kern.prev[p, 1] - u[1])
                        < 1e-9))
            return self._fits_one(P[-1], p, bool(node))
        y = self.model.step(state, u, self.u_prev, self.check.dt)
        p = prev_cell_one(kern.prev, kern.prev_shape, u) if len(kern.prev) > 1 else 0
        return self._fits_one(y, p, True)

    def _nearest_admissible(self, state: np.ndarray, U: np.ndarray, nominal: np.ndarray
                            ) -> tuple[int | None, tuple | None]:
        """The index of the admissible control of ``U`` nearest the nominal
        (range-normalised; the first of equals), or None; and the successors of all of
        ``U`` where they were computed (for :meth:`_best_margin`, when none is admissible).
        The ``NEAREST_FIRST`` nearest are tried first, one by one, while the last answer
        was among them (in clutter it seldom is: then every control is judged at once); the
        answer is the same either way."""
        d = (((U - nominal) * self._scale) ** 2).sum(-1)
        order = np.argsort(d, kind="stable")
        head = order[:NEAREST_FIRST]
        if self._head_first:
            y, p, node, path_ok = self._successors(state, U[head])
            for n, i in enumerate(head):
                if path_ok[n] and self._fits_one(y[n], int(p[n]), bool(node[n])):
                    return int(i), None
            if len(order) == len(head):
                return None, None
        every = self._successors(state, U)
        y, p, node, path_ok = every
        ok = (self._fits(y, p, node) & path_ok)[order]
        if not ok.any():
            self._head_first = False
            return None, every
        first = int(np.argmax(ok))
        self._head_first = first < NEAREST_FIRST
        return int(order[first]), every

    def _best_margin(self, state: np.ndarray, U: np.ndarray, nominal: np.ndarray,
                     successors: tuple | None = None) -> int:
        """Outside the kernel: the control whose grown successor box holds the largest share
        of kernel (entry) cells; ties by clearance, then nearness to the nominal
        (``successors``: those of ``U``, where they are already computed)."""
        y, p, _, path_ok = successors if successors is not None else \
            self._successors(state, U)
        share = self._outside_score(y, p) + path_ok
        clear = self.check.clearance(y[:, :2])
        d = (((U - nominal) * self._scale) ** 2).sum(-1)
        best = share >= share.max() - 1e-9
        clear = np.where(best, clear, -np.inf)
        best &= clear >= clear.max() - 1e-3
        return int(np.argmin(np.where(best, d, np.inf)))

    def filter(self, state: np.ndarray, nominal: np.ndarray, k: int = 0) -> np.ndarray:
        """The nominal control if admissible, else the nearest admissible one, else (outside
        the kernel) the best-margin one; counts an intervention when it replaces the
        nominal."""
        if self._nominal_ok(state, nominal):
            return nominal
        U = np.concatenate([self._grid, self.check.grid(nominal)])
        found, successors = self._nearest_admissible(state, U, nominal)
        if found is not None:
            i = found
        else:
            self.outside_steps += 1
            if not self._warned:
                self._warned = True
                where = "starts" if k == 0 else f"is at step {k}"
                logging.getLogger("tracking").warning(
                    f"{self.LABEL}: the robot {where} outside the safe set at "
                    f"({state[0]:.2f}, {state[1]:.2f}, {state[2]:.2f}): steering by the "
                    "best margin until it is inside")
            i = self._best_margin(state, U, nominal, successors)
        self.interventions += 1
        return U[i].copy()

    def info(self) -> dict[str, Any]:
        return self.safety_info(steps_outside=self.outside_steps, **self._set_info())

    def _set_info(self) -> dict[str, Any]:
        kern = self.kernel
        return {"method": "kernel", "k": self.spec.k,
                "leave_probability": leave_probability(self.spec.k),
                "kernel": {"key": kern.key, "box": list(kern.box),
                           "viable_share": kern.info["viable_cells"]
                           / max(kern.info["free_cells"], 1),
                           "compute_time_s": kern.info["time_s"]}}


class ProbabilityFilter(KernelFilter):
    """The filter on the safe-probability set (``safety.method = "probability"``,
    :mod:`tracking.controllers.safe_probability`): a control is admissible when the
    probability of staying clear for the horizon from its successor (the model's exact
    prediction, read at its nearest node) is at least 1 − δ (``safety.delta``, by
    controller where it is -1: :func:`~tracking.controllers.safety.filter_delta`), and, on a
    plant that moves continuously, its swept path keeps clear. The rest (nearest admissible
    control, outside: the control of the highest probability) is the kernel filter's. On
    a lagged model a command between the previous-command nodes is read at the nearest
    node (the next step, from the exact command, reads again)."""

    LABEL = "safe probability"

    def _make_set(self, scenario: Scenario) -> None:
        o = self.options
        self.spec = ProbabilitySpec(horizon=o.horizon, margin=self.margin)
        self.kernel = probability_for(scenario, self.model, self.spec)
        self.delta = filter_delta(o.delta, self.inner.avoids_obstacles)
        self.level = 1.0 - self.delta

    def _fits(self, y: np.ndarray, p: np.ndarray, node: np.ndarray) -> np.ndarray:
        # compared in float64, as _fits_one compares (numpy 1.x would compare float32)
        return self.kernel.value(y, p).astype(np.float64) >= self.level

    def _fits_one(self, y: np.ndarray, p: int, node: bool) -> bool:
        return self.kernel.value_one(y, p) >= self.level

    def _outside_score(self, y: np.ndarray, p: np.ndarray) -> np.ndarray:
        return self.kernel.value(y, p)

    def _set_info(self) -> dict[str, Any]:
        safe = self.kernel
        return {"method": "probability", "delta": self.delta,
                "horizon": self.spec.horizon,
                "probability": {"key": safe.key, "steps": safe.info["steps"],
                                "safe_share": share_at_least(safe, self.level),
                                "compute_time_s": safe.info["time_s"]}}



__all__ = ["GROW", "KernelFilter", "ProbabilityFilter", "box_cells", "box_inside"]
