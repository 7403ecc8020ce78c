"""OMPL planners (PyPI ``ompl`` 2.x, nanobind bindings) behind the zenav planner protocol.

The adapter plans in a 2-D ``RealVectorStateSpace`` bounded by the map, with *our*
:class:`~.problem.ValidityChecker` as both OMPL's state validity checker (point test) and its
motion validator (exact segment test, a Python ``MotionValidator`` subclass), so OMPL and the
zenav planners are judged by the same collision model.  The objective is path length; the
planner runs for the whole time budget (OMPL's anytime behaviour), or until its path is as short as
the budget's ``target_cost_m`` (the objective's cost threshold), and the best exact solution is
returned unsimplified.  OMPL's global RNG can be seeded only once per process
(:func:`seed_ompl_once`), so OMPL runs are not reproducible per trial.
"""

from __future__ import annotations

import time

import numpy as np

from .problem import PlanCode, PlanningProblem, PlanResult, ValidityChecker, path_length, prepare

#: zenav benchmark name -> OMPL geometric planner class name
OMPL_PLANNERS = {
    "ompl_rrtstar": "RRTstar",
    "ompl_informed_rrtstar": "InformedRRTstar",
    "ompl_bitstar": "BITstar",
}

_seeded = False


def seed_ompl_once(seed: int) -> None:
    """Seed OMPL's process-wide RNG (only the first call has an effect) and silence its log."""
    global _seeded
    from ompl import util as ou

    ou.setLogLevel(ou.LogLevel.LOG_NONE if hasattr(ou, "LogLevel") else ou.LOG_NONE)
    if not _seeded:
        ou.RNG.setSeed(int(seed))
        _seeded = True


class OmplPlanner:
    """An OMPL geometric planner as a zenav :class:`~.problem.Planner`."""

    def __init__(self, name: str) -> None:
        if name not in OMPL_PLANNERS:
            raise ValueError(f"unknown OMPL planner {name!r}; known: {', '.join(OMPL_PLANNERS)}")
        self.name = name

    def plan(self, problem: PlanningProblem, checker: ValidityChecker | None = None) -> PlanResult:
        from ompl import base as ob
        from ompl import geometric as og

        t0 = time.perf_counter()
        checker, refusal = prepare(problem, checker)
        if refusal is not None:
            refusal.time_s = time.perf_counter() - t0
            return refusal
        assert checker is not None
        budget = problem.budget.max_time_s
        if budget is None:
            return PlanResult.failure(PlanCode.BAD_PROBLEM, "OMPL planners need budget.max_time_s")
        seed_ompl_once(problem.seed)

        space = ob.RealVectorStateSpace(2)
        bounds = ob.RealVectorBounds(2)
        for i in range(2):
            bounds.setLow(i, float(checker.bounds_min[i]))
            bounds.setHigh(i, float(checker.bounds_max[i]) - 1e-9)
        space.setBounds(bounds)
        si = ob.SpaceInformation(space)
        si.setStateValidityChecker(lambda s: checker.point_valid(s[0], s[1]))
        validator = _SegmentValidator(si, checker)
        si.setMotionValidator(validator)
        si.setup()
        start, goal = space.allocState(), space.allocState()
        start[0], start[1] = problem.start
        goal[0], goal[1] = problem.goal
        pdef = ob.ProblemDefinition(si)
        pdef.setStartAndGoalStates(start, goal, max(problem.goal_tolerance_m, 1e-6))
        objective = ob.PathLengthOptimizationObjective(si)
        if problem.budget.target_cost_m is not None:  # stop once a path this short is found
            objective.setCostThreshold(ob.Cost(float(problem.budget.target_cost_m)))
        pdef.setOptimizationObjective(objective)
        planner = getattr(og, OMPL_PLANNERS[self.name])(si)
        planner.setProblemDefinition(pdef)
        planner.setup()
        remaining = budget - (time.perf_counter() - t0)
        planner.solve(max(remaining, 1e-3))
        elapsed = time.perf_counter() - t0
        data = ob.PlannerData(si)
        planner.getPlannerData(data)
        nodes = int(data.numVertices())
        if not pdef.hasExactSolution():
            return PlanResult.failure(PlanCode.TIMEOUT, f"{self.name} found no exact solution in "
                                      f"{budget:.3f} s", nodes=nodes, time_s=elapsed)
        sol = pdef.getSolutionPath()
        path = np.array([[sol.getState(i)[0], sol.getState(i)[1]] for i in range(sol.getStateCount())])
        return PlanResult(True, path, path_length(path), nodes, 0, elapsed)


class _SegmentValidator:
    """Factory shim: builds the ``ob.MotionValidator`` subclass lazily (ompl is optional)."""

    def __new__(cls, si: object, checker: ValidityChecker):  # type: ignore[misc]
        from ompl import base as ob

        class SegmentValidator(ob.MotionValidator):
            def __init__(self, si_: object) -> None:
                super().__init__(si_)

            def checkMotion(self, s1: object, s2: object, *rest: object) -> bool:  # noqa: N802
                return checker.segment_valid((s1[0], s1[1]), (s2[0], s2[1]))  # type: ignore[index]

        return SegmentValidator(si)


def ompl_available() -> bool:
    """Whether the optional ``ompl`` package imports."""
    try:
        import ompl.geometric  # noqa: F401
    except ImportError:
        return False
    return True


__all__ = ["OMPL_PLANNERS", "OmplPlanner", "ompl_available", "seed_ompl_once"]
