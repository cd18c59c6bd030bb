//! Occupancy-grid worlds and simulated laser scans: a floor of rooms joined by doors, and
//! scans ray cast on it with the beam model's noise (for the range-finder models and the
//! localisers that use them).

use nalgebra::{Vector2, Vector3};
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use crate::models::{BeamModel, OccupancyGrid, OccupancyGridError};

/// A floor of `rooms_x × rooms_y` square rooms of side `room_size` (m), walls one cell thick,
/// a 1 m door in the middle of every wall between two rooms; origin at (0, 0).
pub fn rooms_world(
    rooms_x: usize,
    rooms_y: usize,
    room_size: f64,
    resolution: f64,
) -> Result<OccupancyGrid, OccupancyGridError> {
    let cells = |metres: f64| (metres / resolution).round() as usize;
    let per_room = cells(room_size).max(3);
    let (width, height) = (rooms_x * per_room + 1, rooms_y * per_room + 1);
    let mut grid = OccupancyGrid::new(width, height, resolution, Vector2::zeros())?;
    let door = cells(1.0).max(1);
    let in_door = |k: usize| {
        let within = k % per_room;
        let middle = per_room / 2;
        within + door / 2 >= middle && within < middle + door.div_ceil(2)
    };
    for j in 0..height {
        for i in 0..width {
            let on_x_wall = i % per_room == 0;
            let on_y_wall = j % per_room == 0;
            let outer = i == 0 || j == 0 || i == width - 1 || j == height - 1;
            let wall =
                (on_x_wall && (outer || !in_door(j))) || (on_y_wall && (outer || !in_door(i)));
            grid.set(i, j, wall);
        }
    }
    Ok(grid)
}

/// One beam of a scan.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScanBeam {
    /// The beam's direction in the robot frame (rad).
    pub bearing: f64,
    /// The measured range (m).
    pub range: f64,
    /// The range ray casting gives on the true map (m), for learning the model.
    pub expected: f64,
}

/// A scan from `pose`: `beams` rays spread evenly over `field_of_view` (centred on the
/// heading), each range drawn from `model` around the ray-cast range.
pub fn simulate_scan(
    grid: &OccupancyGrid,
    pose: &Vector3<f64>,
    beams: usize,
    field_of_view: f64,
    model: &BeamModel,
    rng: &mut StdRng,
) -> Vec<ScanBeam> {
    (0..beams)
        .map(|k| {
            let bearing = if beams > 1 {
                -field_of_view / 2.0 + field_of_view * k as f64 / (beams - 1) as f64
            } else {
                0.0
            };
            let expected = grid.cast(pose, bearing, model.max_range);
            ScanBeam {
                bearing,
                range: model.sample(expected, rng),
                expected,
            }
        })
        .collect()
}
