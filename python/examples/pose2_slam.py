"""GTSAM's Pose2SLAMExample with tether: five poses on a square, the loop closed by the last
measurement, optimised with Levenberg-Marquardt, and each pose's marginal covariance."""

import math

import numpy as np

import tether
from tether import noise

PRIOR = noise.Diagonal.sigmas([0.3, 0.3, 0.1])
ODOMETRY = noise.Diagonal.sigmas([0.2, 0.2, 0.1])

graph = tether.FactorGraph()
graph.add_prior_pose2(1, tether.Pose2(0, 0, 0), PRIOR, residual="lie")
graph.add_between_pose2(1, 2, tether.Pose2(2, 0, 0), ODOMETRY, residual="lie")
graph.add_between_pose2(2, 3, tether.Pose2(2, 0, math.pi / 2), ODOMETRY, residual="lie")
graph.add_between_pose2(3, 4, tether.Pose2(2, 0, math.pi / 2), ODOMETRY, residual="lie")
graph.add_between_pose2(4, 5, tether.Pose2(2, 0, math.pi / 2), ODOMETRY, residual="lie")
graph.add_between_pose2(5, 2, tether.Pose2(2, 0, math.pi / 2), ODOMETRY, residual="lie")  # the loop

initial = tether.Values()
for key, pose in {1: (0.5, 0.0, 0.2), 2: (2.3, 0.1, -0.2), 3: (4.1, 0.1, math.pi / 2),
                  4: (4.0, 2.0, math.pi), 5: (2.1, 2.1, -math.pi / 2)}.items():
    initial.insert(key, tether.Pose2(*pose))

result, summary = tether.optimize(graph, initial, tether.Options(algorithm="lm"))
print(summary)
marginals = tether.Marginals(graph, result)
for key in range(1, 6):
    print(f"x{key} = {result.at(key)}\ncovariance:\n{np.array2string(marginals.marginal(key), precision=5)}")
assert summary.converged and summary.final_error < 1e-10
