//! Laser runs in an occupancy-grid world: a robot tours the rooms of a floor (a
//! [`rooms_world`] with centred doors, a [`random_rooms_world`], or an [`office_world`] of
//! rooms along a corridor), following a path planned
//! through the doors with clearance from the walls, and scans with a laser whose ranges the
//! beam model draws around the ray-cast ones. The run is a tether [`Log`] — velocity commands,
//! scans, the true poses — beside its map, the input of `tether localize --map MAP.yaml`.
//!
//! The path: Dijkstra over the free cells at least `CLEARANCE` from an occupied one, each step
//! costing its length times `1 + 0.5 m / clearance` (so the path keeps to the middle of doors
//! and rooms). The controller (pure pursuit on the true pose): a target 0.6 m ahead on the
//! path, `ω = clamp(1.5 α, ±1.2 rad/s)` for the heading error α, `v = speed · cos² α` (a turn
//! in place beyond 90°). The executed command is the commanded one with the motion noise of
//! [`execute_command`]; a draw that would end in a wall is redrawn.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use nalgebra::{Vector2, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::rooms::{office_world, random_rooms_world, rooms_world, simulate_scan};
use super::slam_run::execute_command;
use crate::geometry::{SE2, wrap_angle};
use crate::io::{ControlRecords, Log, TimedControl, TimedPose, TimedScan};
use crate::models::{
    BeamModel, Laser, OccupancyGrid, OccupancyGridError, VelocityControl, VelocityNoise,
    VelocityNoiseDensity,
};

/// The free space the planned path keeps from every wall (m).
const CLEARANCE: f64 = 0.35;
/// How far ahead on the path the controller steers to (m).
const LOOKAHEAD: f64 = 0.6;
/// The office's corridor width (m).
const OFFICE_CORRIDOR: f64 = 2.0;

/// Which floor the robot drives in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum World {
    /// Doors at seeded places: rooms that can be told apart.
    Rooms,
    /// Doors in the middle of every wall: every room looks like its mirror images.
    Symmetric,
    /// Rooms on both sides of a 2 m corridor, each with one door onto it at a seeded place
    /// (`rooms[0]` rooms per side).
    Office,
}

/// A laser run's settings.
#[derive(Clone, Debug, PartialEq)]
pub struct LaserRunConfig {
    /// The rooms' layout.
    pub world: World,
    /// Rooms along x and y.
    pub rooms: [usize; 2],
    /// Side of a room (m).
    pub room_size: f64,
    /// Cell side of the grid (m).
    pub resolution: f64,
    /// Steps driven.
    pub steps: usize,
    /// Seconds per step (one command and one scan per step).
    pub dt: f64,
    /// Cruise speed (m/s).
    pub speed: f64,
    /// Table 5.3's α noise of the executed commands.
    pub motion_noise: VelocityNoise,
    /// A standard deviation added to every pose coordinate per step.
    pub motion_floor: f64,
    /// The laser's beams.
    pub laser: Laser,
    /// The beam model the ranges are drawn from (its `max_range` is the laser's).
    pub beam_model: BeamModel,
    /// After this step the robot is carried to the middle of another room without odometry.
    pub kidnap: Option<usize>,
    /// The random seed: the same seed gives the same run.
    pub seed: u64,
}

impl Default for LaserRunConfig {
    /// A floor of 3 × 2 rooms of 5 m at 0.1 m cells, 300 steps at 10 Hz and 0.4 m/s, a 72-beam
    /// laser over 355° to 8 m.
    fn default() -> Self {
        let max_range = 8.0;
        Self {
            world: World::Rooms,
            rooms: [3, 2],
            room_size: 5.0,
            resolution: 0.1,
            steps: 300,
            dt: 0.1,
            speed: 0.4,
            motion_noise: VelocityNoise {
                alpha: [0.1, 0.02, 0.02, 0.1],
            },
            motion_floor: 0.002,
            laser: Laser::spread(72, std::f64::consts::TAU * 71.0 / 72.0, max_range),
            beam_model: BeamModel {
                weights: [0.9, 0.03, 0.02, 0.05],
                sigma_hit: 0.03,
                lambda_short: 1.0,
                max_range,
            },
            kidnap: None,
            seed: 1,
        }
    }
}

/// A laser run and the map it was driven in.
#[derive(Clone, Debug, PartialEq)]
pub struct LaserRun {
    /// The occupancy grid the robot drove in.
    pub grid: OccupancyGrid,
    /// Velocity records, a scan and a true pose after every step; the motion-noise densities
    /// of the simulated noise; the start pose.
    pub log: Log,
}

/// Simulates a laser run (module docs). Fails on a floor the settings cannot make.
pub fn simulate_laser_run(config: &LaserRunConfig) -> Result<LaserRun, OccupancyGridError> {
    let [rx, ry] = config.rooms;
    let s = config.room_size;
    let (grid, rows) = match config.world {
        World::Symmetric => (rooms_world(rx, ry, s, config.resolution)?, ry),
        World::Rooms => (
            random_rooms_world(rx, ry, s, config.resolution, config.seed)?,
            ry,
        ),
        World::Office => (
            office_world(rx, s, OFFICE_CORRIDOR, config.resolution, config.seed)?,
            2,
        ),
    };
    let planner = Planner::new(&grid);
    let mut rng = StdRng::seed_from_u64(config.seed);
    // The tour: the rooms' centres in a serpentine order (a loop through the corridor in the
    // office), from a seeded room.
    let centre = |k: usize| {
        let (row, col) = (k / rx, k % rx);
        let col = if row % 2 == 0 { col } else { rx - 1 - col };
        let corridor = if config.world == World::Office && row > 0 {
            OFFICE_CORRIDOR
        } else {
            0.0
        };
        Vector2::new((col as f64 + 0.5) * s, (row as f64 + 0.5) * s + corridor)
    };
    let rooms = rx * rows;
    let mut goal = rng.random_range(0..rooms);
    let jitter = config.room_size / 6.0;
    let start = centre(goal)
        + Vector2::new(
            rng.random_range(-jitter..jitter),
            rng.random_range(-jitter..jitter),
        );
    let mut pose = Vector3::new(start.x, start.y, rng.random_range(-3.1..3.1));
    let mut path: Vec<Vector2<f64>> = Vec::new();
    let mut log = Log {
        motion_noise: Some(VelocityNoiseDensity::from_per_step(
            &config.motion_noise,
            config.motion_floor,
            config.dt,
        )),
        start: Some(SE2::new(pose.x, pose.y, pose.z)),
        laser: Some(config.laser),
        truth: vec![TimedPose {
            t: 0.0,
            pose: SE2::new(pose.x, pose.y, pose.z),
        }],
        ..Log::default()
    };
    let mut controls = Vec::with_capacity(config.steps);
    for k in 0..config.steps {
        // Drop the path's points behind the robot; on arrival, plan to the next room.
        while path.len() > 1 && (path[0] - pose.xy()).norm() < LOOKAHEAD {
            path.remove(0);
        }
        if path.len() <= 1 && path.first().is_none_or(|p| (p - pose.xy()).norm() < 0.3) {
            goal = (goal + 1) % rooms;
            path = planner.path(&pose.xy(), &centre(goal));
        }
        let u = match path.first() {
            Some(target) => {
                let to = target - pose.xy();
                let alpha = wrap_angle(to.y.atan2(to.x) - pose.z);
                VelocityControl {
                    v: config.speed * alpha.cos().max(0.0).powi(2),
                    omega: (1.5 * alpha).clamp(-1.2, 1.2),
                    dt: config.dt,
                }
            }
            None => VelocityControl {
                v: 0.0,
                omega: 0.0,
                dt: config.dt,
            },
        };
        let mut next = pose;
        for _ in 0..20 {
            let draw = execute_command(
                &pose,
                &u,
                &config.motion_noise,
                config.motion_floor,
                None,
                &mut rng,
            );
            if !grid.is_occupied(&draw.xy()) {
                next = draw;
                break;
            }
        }
        pose = Vector3::new(next.x, next.y, wrap_angle(next.z));
        if config.kidnap == Some(k + 1) {
            let other = (goal + 1 + rng.random_range(0..rooms.max(2) - 1)) % rooms;
            let c = centre(other);
            pose = Vector3::new(c.x, c.y, rng.random_range(-3.1..3.1));
            goal = other;
            path.clear();
        }
        let t = (k + 1) as f64 * config.dt;
        controls.push(TimedControl {
            t: k as f64 * config.dt,
            v: u.v,
            omega: u.omega,
        });
        log.truth.push(TimedPose {
            t,
            pose: SE2::new(pose.x, pose.y, pose.z),
        });
        let scan = simulate_scan(&grid, &pose, &config.laser, &config.beam_model, &mut rng);
        log.scans.push(TimedScan {
            t,
            ranges: scan.iter().map(|b| b.range).collect(),
        });
    }
    log.controls = ControlRecords::Velocity(controls);
    Ok(LaserRun { grid, log })
}

/// Shortest paths over the free cells with clearance (module docs).
struct Planner<'a> {
    grid: &'a OccupancyGrid,
    clearance: Vec<f64>,
}

impl<'a> Planner<'a> {
    fn new(grid: &'a OccupancyGrid) -> Self {
        Self {
            grid,
            clearance: grid.distance_field(),
        }
    }

    fn centre(&self, (i, j): (usize, usize)) -> Vector2<f64> {
        self.grid.origin() + Vector2::new(i as f64 + 0.5, j as f64 + 0.5) * self.grid.resolution()
    }

    /// The cell centres from `from` to `to`, `to` last; empty when no path keeps the
    /// clearance (then the robot stands still).
    fn path(&self, from: &Vector2<f64>, to: &Vector2<f64>) -> Vec<Vector2<f64>> {
        let (w, h) = self.grid.size();
        let (Some(a), Some(b)) = (self.grid.cell(from), self.grid.cell(to)) else {
            return Vec::new();
        };
        let index = |(i, j): (usize, usize)| j * w + i;
        let passable = |c: (usize, usize)| self.clearance[index(c)] >= CLEARANCE;
        let mut cost = vec![f64::INFINITY; w * h];
        let mut previous = vec![usize::MAX; w * h];
        let mut queue = BinaryHeap::new();
        cost[index(a)] = 0.0;
        queue.push(Reverse((0u64, index(a))));
        let r = self.grid.resolution();
        while let Some(Reverse((_, k))) = queue.pop() {
            if k == index(b) {
                break;
            }
            let (i, j) = (k % w, k / w);
            for (di, dj) in [
                (-1i64, 0i64),
                (1, 0),
                (0, -1),
                (0, 1),
                (-1, -1),
                (-1, 1),
                (1, -1),
                (1, 1),
            ] {
                let (ni, nj) = (i as i64 + di, j as i64 + dj);
                if ni < 0 || nj < 0 || ni >= w as i64 || nj >= h as i64 {
                    continue;
                }
                let n = (ni as usize, nj as usize);
                if !passable(n) && n != b {
                    continue;
                }
                let length = r * ((di * di + dj * dj) as f64).sqrt();
                let c = cost[k] + length * (1.0 + 0.5 / self.clearance[index(n)].max(r));
                if c < cost[index(n)] {
                    cost[index(n)] = c;
                    previous[index(n)] = k;
                    // Costs are non-negative: their bits order as the numbers do.
                    queue.push(Reverse((c.to_bits(), index(n))));
                }
            }
        }
        if cost[index(b)].is_infinite() {
            return Vec::new();
        }
        let mut cells = vec![index(b)];
        while let Some(&k) = cells.last().filter(|&&k| k != index(a)) {
            cells.push(previous[k]);
        }
        cells.reverse();
        cells
            .into_iter()
            .map(|k| self.centre((k % w, k / w)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_robot_tours_the_rooms_without_entering_a_wall() {
        for world in [World::Rooms, World::Office] {
            tour(world);
        }
    }

    fn tour(world: World) {
        let config = LaserRunConfig {
            world,
            steps: 600,
            ..LaserRunConfig::default()
        };
        let run = simulate_laser_run(&config).unwrap();
        assert_eq!(run.log.scans.len(), 600);
        assert!(run.log.scans.iter().all(|s| s.ranges.len() == 72));
        let visited: std::collections::BTreeSet<(i64, i64)> = run
            .log
            .truth
            .iter()
            .map(|p| {
                assert!(
                    !run.grid.is_occupied(&p.pose.t),
                    "in a wall at {:?}",
                    p.pose.t
                );
                (
                    (p.pose.t.x / config.room_size).floor() as i64,
                    (p.pose.t.y / config.room_size).floor() as i64,
                )
            })
            .collect();
        assert!(visited.len() >= 3, "{world:?}: rooms visited: {visited:?}");
    }
}
