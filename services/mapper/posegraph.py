"""The pose graph of the SLAM back end, optimised by GTSAM's iSAM2 (pure core, no Zenoh).

GTSAM (Georgia Tech, BSD) ships Python wheels of a maintained C++ library: Pose2 variables,
between-factors with robust noise models (``noiseModel.Robust`` with a Cauchy kernel here) and
iSAM2, which re-linearises only what a new factor touches, so adding one node costs about
a millisecond and a loop closure a few, at thousands of nodes.  Writing and tuning a sparse
non-linear solver of that quality ourselves is not a good use of this project.

Nodes are keyframes (robot poses, x y yaw in the map frame); edges are relative poses
``inverse(pose_i) o pose_j`` with a diagonal standard deviation (x, y, yaw).  Sequential edges
come from the front end (scan matching with odometry), loop edges from the loop-closure search;
loop edges carry the robust kernel, so one wrong closure that slipped through bends the graph
far less than a squared error would let it.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from zenav.services.mapper.settings import BackendConfig


@dataclass(frozen=True)
class Edge:
    i: int
    j: int
    rel: tuple[float, float, float]
    sigma: tuple[float, float, float]
    loop: bool


def _pose2(p) -> gtsam.Pose2:
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


class PoseGraph:
    """Keyframe poses and the edges between them; ``optimise()`` after adding edges.

    Args:
        loop_kernel: Cauchy kernel width of loop edges, in standard deviations.
        relinearize_threshold / relinearize_skip: iSAM2's (see ``gtsam.ISAM2Params``).
    """

    def __init__(self, loop_kernel: float = BackendConfig.loop_kernel, relinearize_threshold: float = 0.01,
                 relinearize_skip: int = 1) -> None:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(relinearize_threshold)
        params.relinearizeSkip = relinearize_skip
        self._isam = gtsam.ISAM2(params)
        self._loop_kernel = float(loop_kernel)
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._estimate: gtsam.Values | None = None
        self.edges: list[Edge] = []
        self.priors: list[tuple[int, tuple[float, float, float], tuple[float, float, float]]] = []
        self.guesses: list[np.ndarray] = []     # the pose each node was added with
        self.loops = 0
        self.updates = 0

    def __len__(self) -> int:
        return len(self.guesses)

    def add_node(self, guess: np.ndarray) -> int:
        """A new node at ``guess`` (its first one is fixed there by a prior); its index."""
        k = len(self.guesses)
        g = np.asarray(guess, dtype=np.float64).reshape(3).copy()
        self.guesses.append(g)
        self._new_values.insert(k, _pose2(g))
        if k == 0:
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-3, 1e-3, 1e-4]))
            self._new_factors.add(gtsam.PriorFactorPose2(0, _pose2(g), noise))
        return k

    def add_edge(self, i: int, j: int, rel: np.ndarray, sigma: tuple[float, float, float],
                 loop: bool = False) -> None:
        """``pose_j`` seen from ``pose_i`` is ``rel``, within ``sigma`` (x, y, yaw)."""
        if not (0 <= i < len(self.guesses) and 0 <= j < len(self.guesses)) or i == j:
            raise ValueError(f"edge ({i}, {j}) between unknown or equal nodes")
        r = np.asarray(rel, dtype=np.float64).reshape(3)
        s = np.asarray(sigma, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(r)) and np.all(s > 0)):
            raise ValueError(f"edge ({i}, {j}): bad relative pose {r} or sigma {s}")
        noise = gtsam.noiseModel.Diagonal.Sigmas(s)
        if loop:
            noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(self._loop_kernel),
                                                   noise)
            self.loops += 1
        self._new_factors.add(gtsam.BetweenFactorPose2(i, j, _pose2(r), noise))
        self.edges.append(Edge(i, j, (float(r[0]), float(r[1]), float(r[2])),
                               (float(s[0]), float(s[1]), float(s[2])), bool(loop)))

    def add_prior(self, k: int, pose: np.ndarray, sigma: tuple[float, float, float]) -> None:
        """Node ``k`` is at ``pose`` (map frame) within ``sigma``: an absolute measurement (an
        autopilot's EKF position), with a Huber kernel against its glitches."""
        if not 0 <= k < len(self.guesses):
            raise ValueError(f"prior on unknown node {k}")
        p = np.asarray(pose, dtype=np.float64).reshape(3)
        sg = np.asarray(sigma, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(p)) and np.all(sg > 0)):
            raise ValueError(f"prior on node {k}: bad pose {p} or sigma {sg}")
        noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.345),
                                               gtsam.noiseModel.Diagonal.Sigmas(sg))
        self._new_factors.add(gtsam.PriorFactorPose2(k, _pose2(p), noise))
        self.priors.append((k, (float(p[0]), float(p[1]), float(p[2])), (float(sg[0]), float(sg[1]), float(sg[2]))))

    def optimise(self, extra_iterations: int = 0) -> None:
        """Hand the new nodes and edges to iSAM2 (and iterate ``extra_iterations`` more times:
        after a loop closure the first update is a single Gauss-Newton step)."""
        if self._new_factors.size() or self._new_values.size():
            self._isam.update(self._new_factors, self._new_values)
            self._new_factors = gtsam.NonlinearFactorGraph()
            self._new_values = gtsam.Values()
            self.updates += 1
        for _ in range(extra_iterations):
            self._isam.update()
        self._estimate = None

    def pose(self, k: int) -> np.ndarray:
        """Node ``k``'s optimised pose (its guess while not yet optimised)."""
        if self._new_values.exists(k):
            return self.guesses[k].copy()
        p = self._isam.calculateEstimatePose2(k)
        return np.array([p.x(), p.y(), p.theta()])

    def poses(self) -> np.ndarray:
        """Every node's pose, (N, 3)."""
        out = np.array(self.guesses, dtype=np.float64).reshape(-1, 3)
        if self._estimate is None and self._isam.size():
            self._estimate = self._isam.calculateEstimate()
        if self._estimate is not None:
            for k in range(len(out)):
                if self._estimate.exists(k):
                    p = self._estimate.atPose2(k)
                    out[k] = (p.x(), p.y(), p.theta())
        return out

    # -- persistence: the graph is its guesses and edges; a restart rebuilds it from them
    def state(self) -> dict:
        return {"guesses": np.array(self.guesses, dtype=np.float64).reshape(-1, 3),
                "poses": self.poses(),
                "edges": [(e.i, e.j, *e.rel, *e.sigma, int(e.loop)) for e in self.edges],
                "priors": [(k, *p, *sg) for k, p, sg in self.priors]}

    @classmethod
    def from_state(cls, state: dict, **kwargs) -> PoseGraph:
        g = cls(**kwargs)
        start = np.asarray(state.get("poses", state["guesses"]), dtype=np.float64).reshape(-1, 3)
        for p in start:
            g.add_node(p)
        for row in state["edges"]:
            i, j = int(row[0]), int(row[1])
            g.add_edge(i, j, np.array(row[2:5]), tuple(row[5:8]), loop=bool(row[8]))
        for row in state.get("priors", []):
            g.add_prior(int(row[0]), np.array(row[1:4]), tuple(row[4:7]))
        g.optimise(extra_iterations=2)
        return g
