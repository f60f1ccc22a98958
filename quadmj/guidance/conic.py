"""Re-solving a parametrized (DPP) cvxpy problem with Clarabel, without cvxpy's per-solve reductions.

SCvx solves the same convex subproblem again and again with new parameters (the half-spaces, the trust region,
the boundary conditions). cvxpy keeps the map from the parameters to the cone program's data (``c``, ``A``,
``b``) after the first solve, but each ``problem.solve`` still walks its reduction chain forward and backward
and rebuilds Clarabel's data: on the 30-knot SCvx subproblem about as much time as Clarabel's own interior
point (measured in ``tests/unit/test_conic.py``'s docstring). :class:`ClarabelResolver` takes the map once
and then, per solve:

1. stacks the parameters' values into cvxpy's parameter vector (the layout cvxpy built: ``param_id_to_col``,
   column-major values, a trailing 1 for the constant part);
2. multiplies it by the map's condensed form (one sparse matrix-vector product) into the values of ``A`` (its
   sparsity pattern fixed: every entry a parameter can touch is kept, zero or not) and of ``b`` and ``c``;
3. hands them to one Clarabel solver object (``update``: same pattern, no new symbolic factorization) and
   writes the primal solution into the problem's variables (their columns in cvxpy's stacked variable).

The cone program is cvxpy's own (``problem.get_problem_data``), so the optimum is the one ``problem.solve``
finds; the test solves both ways on the same parameters. Only problems whose variables all reach the cone
program unchanged are taken (no variable attributes such as ``nonneg``, which cvxpy replaces by new variables;
no quadratic objective): others raise ``ValueError`` at construction and the caller keeps ``problem.solve``.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

__all__ = ["ClarabelResolver", "STATUS"]

# Clarabel's status names -> cvxpy's statuses (what quadmj.guidance.lcvx.solve_problem reads).
STATUS = {
    "Solved": cp.OPTIMAL,
    "AlmostSolved": cp.OPTIMAL_INACCURATE,
    "PrimalInfeasible": cp.INFEASIBLE,
    "AlmostPrimalInfeasible": cp.INFEASIBLE_INACCURATE,
    "DualInfeasible": cp.UNBOUNDED,
    "AlmostDualInfeasible": cp.UNBOUNDED_INACCURATE,
}


class ClarabelResolver:
    """Solve ``problem`` (a DPP cvxpy problem, its parameters set) with Clarabel from cvxpy's cached data map.

    Parameters
    ----------
    problem : cvxpy.Problem
        Disciplined parametrized; every variable without attributes; a linear or conic objective.

    Raises
    ------
    ValueError
        The problem cannot be re-solved this way (see the module docstring): use ``problem.solve``.
    """

    def __init__(self, problem: cp.Problem) -> None:
        from cvxpy import settings as s
        from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import dims_to_solver_cones

        if not problem.is_dpp():
            raise ValueError("the problem is not DPP")
        data, _, _ = problem.get_problem_data(cp.CLARABEL)
        pp = data[s.PARAM_PROB]
        if getattr(pp, "P", None) is not None:
            raise ValueError("a quadratic objective")
        if data.get(s.LOWER_BOUNDS) is not None or data.get(s.UPPER_BOUNDS) is not None:
            raise ValueError("variable bounds")
        self.problem = problem
        self._vars = []
        for v in problem.variables():
            col = pp.var_id_to_col.get(v.id)
            if col is None or any(bool(a) for a in v.attributes.values() if a is not None):
                raise ValueError(f"variable {v.name()} does not reach the cone program unchanged")
            self._vars.append((v, int(col), int(v.size), v.shape))
        from cvxpy.lin_ops.lin_op import CONSTANT_ID

        self._n_param = int(pp.total_param_size) + 1
        self._pvec = np.zeros(self._n_param)
        self._params = []
        for pid, col in pp.param_id_to_col.items():
            if pid == CONSTANT_ID:
                self._pvec[col] = 1.0  # the constant part's column
            else:
                self._params.append((pp.id_to_param[pid], int(col), int(pp.param_id_to_size[pid])))
        ra = pp.reduced_A
        ra.cache(keep_zeros=True)
        indices, indptr, shape = ra.problem_data_index
        self._map_A = sp.csr_matrix(ra.reduced_mat)
        self.m, n1 = int(shape[0]), int(shape[1])
        self.n = n1 - 1
        self._nA = int(indptr[-2])  # entries of A; the last column (the constant b) follows
        self._A_idx, self._A_ptr = np.asarray(indices[: self._nA]), np.asarray(indptr[:-1])
        self._b_rows = np.asarray(indices[self._nA :])
        self._map_c = sp.csr_matrix(pp.q)  # (n + 1, parameters + 1): the objective's c, then its constant
        self._cones = dims_to_solver_cones(data["dims"])
        self._P = sp.csc_matrix((self.n, self.n))
        self._solvers: dict[tuple, object] = {}
        self.status: str | None = None
        self.iterations = 0

    def _data(self) -> tuple[np.ndarray, sp.csc_matrix, np.ndarray, float]:
        """(q, A, b, objective offset) of Clarabel's ``min qᵀx s.t. A x + s = b, s in K`` at the current parameters."""
        pv = self._pvec
        for p, col, size in self._params:
            val = p.value
            if val is None:
                raise ValueError(f"parameter {p.name()} has no value")
            pv[col : col + size] = np.ravel(val, order="F")
        vals = self._map_A @ pv
        A = sp.csc_matrix((-vals[: self._nA], self._A_idx, self._A_ptr), shape=(self.m, self.n))
        b = np.zeros(self.m)
        b[self._b_rows] = vals[self._nA :]
        cfull = np.asarray(self._map_c @ pv).ravel()
        return cfull[:-1], A, b, float(cfull[-1])

    def solve(self, **settings) -> str:
        """Solve at the parameters' current values; write the variables; return cvxpy's status.

        ``settings``: Clarabel settings (``solver`` is ignored), e.g. ``iterative_refinement_enable=False``.
        One solver object is kept per distinct settings and updated with the new data.
        """
        import clarabel

        q, A, b, _ = self._data()
        opts = {k: v for k, v in settings.items() if k != "solver"}
        key = tuple(sorted(opts.items()))
        solver = self._solvers.get(key)
        if solver is None:
            st = clarabel.DefaultSettings()
            st.verbose = False
            for k, v in opts.items():
                setattr(st, k, v)
            solver = self._solvers[key] = clarabel.DefaultSolver(self._P, q, A, b, self._cones, st)
        else:
            solver.update(q=q, A=A, b=b)
        sol = solver.solve()
        self.iterations = int(sol.iterations)
        status = STATUS.get(str(sol.status).split(".")[-1], cp.SOLVER_ERROR)
        self.status = status
        if status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            x = np.asarray(sol.x)
            for v, col, size, shape in self._vars:
                v.save_value(x[col : col + size].reshape(shape, order="F"))
        return status
