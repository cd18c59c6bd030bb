"""A factor written in Python: a range-only beacon measurement `r = ‖t − b‖ − z` on SE(2)
poses, first one factor at a time, then the same factors vectorised over numpy arrays (one
call per linearisation coordinate for all of them). Jacobians are central differences."""

import numpy as np

import tether

rng = np.random.default_rng(0)
beacons = np.array([[0.0, 10.0], [10.0, 0.0], [-10.0, -5.0]])
truth = np.array([[3.0 * np.cos(a), 3.0 * np.sin(a), a + np.pi / 2] for a in np.linspace(0, np.pi, 20)])

# every pose sees every beacon: the pose index, the beacon index and the measured range
sightings = np.array([(k, b) for k in range(len(truth)) for b in range(len(beacons))])
ranges = np.linalg.norm(truth[sightings[:, 0], :2] - beacons[sightings[:, 1]], axis=1) + rng.normal(scale=0.01, size=len(sightings))


def odometry_graph():
    graph = tether.FactorGraph()
    graph.add_prior_pose2(0, tether.Pose2(*truth[0]), np.eye(3) * 1e4)
    for k in range(1, len(truth)):
        z = tether.Pose2(*truth[k - 1]).between(tether.Pose2(*truth[k]))
        graph.add_between_pose2(k - 1, k, z, np.diag([100.0, 100.0, 1.0]))  # a poor heading
    return graph


def range_one(beacon, z):
    def residual(values):
        (pose,) = values
        return [np.linalg.norm(pose.translation() - beacon) - z]
    return residual


def range_many(slots, rows):
    (poses,) = slots  # (n, 3) rows (x, y, θ)
    return (np.linalg.norm(poses[:, :2] - beacons[sightings[rows, 1]], axis=1) - ranges[rows])[:, None]


one, many = odometry_graph(), odometry_graph()
for (k, b), z in zip(sightings, ranges):
    one.add_custom([int(k)], range_one(beacons[b], z), [[1e4]])
many.add_custom_many(sightings[:, :1], range_many, np.array([[1e4]]))

initial = tether.Values()
initial.insert_poses2(np.arange(len(truth)), truth + rng.normal(scale=0.3, size=truth.shape))
for name, graph in (("one at a time", one), ("vectorised", many)):
    result, summary = tether.optimize(graph, initial)
    error = np.abs(result.poses2()[1][:, :2] - truth[:, :2]).max()
    print(f"{name}: chi2 {summary.final_chi2:.4f} in {summary.iterations} iterations, "
          f"{summary.total_time * 1e3:.1f} ms, worst position error {error:.3f} m")
    assert summary.converged and error < 0.05
